"""Reading a bus recording: wire messages back from ``recording.mcap``, and frames for replay.

A bus recording (written by :mod:`corral.record.bus_recorder`) has one channel
per key with a ``corral.wire.<Type>`` schema.  Its message encoding is
``msgpack`` (the wire bytes as they were sent; since the recorder stopped
re-encoding) or ``json`` (recordings of older versions); :func:`wire_messages`
decodes both into :mod:`wire.messages` structs, after the run, with the same
validation as a node (:class:`wire.codec.Codec`: rejected payloads are counted
and skipped).  :func:`to_json` (``python -m corral.record.bus_reader IN --json OUT``)
writes a JSON copy after the run, for viewers that do not read msgpack.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

import msgspec
import numpy as np
from mcap.records import Message as McapMessage

from wire.messages import CmdMsg, CtlMsg, Message, ReportMsg, StateMsg, TickMsg
from wire.scenario import Scenario

from .recover import Recovered

__all__ = ["WIRE_SCHEMA_PREFIX", "wire_type_for_key", "is_wire_channel", "is_bus_recording", "wire_messages",
           "WireDecoder", "frames_from_bus", "to_json"]

log = logging.getLogger("corral.record.bus")

WIRE_SCHEMA_PREFIX = "corral.wire."


def wire_type_for_key(key: str) -> type | None:
    """The wire message type carried on ``key`` (None for keys the recorder skips)."""
    parts = key.split("/")
    if len(parts) < 3:
        return None
    tail = parts[2:]
    if tail[0] in ("agent", "leader") and tail[-1] == "state":
        return StateMsg
    if tail[0] == "agent" and tail[-1] == "cmd":
        return CmdMsg
    if tail == ["world", "tick"]:
        return TickMsg
    if tail[0] == "ctl":
        return CtlMsg
    if tail[0] == "report":
        return ReportMsg
    return None


def is_wire_channel(rec: Recovered, channel_id: int) -> bool:
    """Whether the channel carries wire messages (its schema is a ``corral.wire.*`` one)."""
    ch = rec.channels.get(channel_id)
    schema = rec.schemas.get(ch.schema_id) if ch is not None else None
    return schema is not None and schema.name.startswith(WIRE_SCHEMA_PREFIX)


def is_bus_recording(rec: Recovered) -> bool:
    """Whether ``rec`` was written by the bus recorder (it has wire channels)."""
    return any(is_wire_channel(rec, cid) for cid in rec.channels)


class WireDecoder:
    """Payload of a wire channel -> message, for either message encoding (counts in ``codec``)."""

    def __init__(self) -> None:
        from wire.codec import Codec

        self.codec = Codec(max_bytes=1 << 40)  # a recording's reports may be large; the recorder capped them
        self._json = msgspec.json.Decoder(Message)

    def decode(self, encoding: str, data: bytes, where: str = "") -> Message | None:
        """The message in ``data`` (``encoding`` = the channel's message encoding), or None (counted)."""
        if encoding == "msgpack":
            return self.codec.decode(data, where=where)
        if encoding == "json":
            try:
                return self._json.decode(data)
            except msgspec.DecodeError:  # ValidationError is a DecodeError
                self.codec.reject("schema", where)
                return None
        self.codec.reject("malformed", where)
        return None


def wire_messages(rec: Recovered) -> Iterator[tuple[str, Message, McapMessage]]:
    """(topic, decoded message, MCAP record) of every wire message of ``rec``, in file order.

    Messages whose kind is not the one of their key are skipped (as the recorder
    does), so is every payload the codec rejects.
    """
    dec = WireDecoder()
    for m in rec.messages:
        if not is_wire_channel(rec, m.channel_id):
            continue
        ch = rec.channels[m.channel_id]
        typ = wire_type_for_key(ch.topic)
        msg = dec.decode(ch.message_encoding, m.data, ch.topic)
        if msg is None or typ is None or not isinstance(msg, typ):
            continue
        yield ch.topic, msg, m
    if dec.codec.total_rejected:
        log.warning("bus recording: %d payloads rejected by the codec (%s)", dec.codec.total_rejected,
                    {k: v for k, v in dec.codec.rejected.items() if v})


def frames_from_bus(rec: Recovered, sc: Scenario, every: int = 10) -> list[dict]:
    """Frames (every ``every`` ticks) from a bus recording: world ticks, commands, leader states.

    Decimated channels (channel metadata ``decimate``) only have the ticks that are
    multiples of their N; ``every`` should be a multiple of it (a warning says so).
    """
    from plant.graph import build_graph

    for ch in rec.channels.values():
        n = int(ch.metadata.get("decimate", "1"))
        if n > 1 and every % n:
            log.warning("frames every %d ticks, but %s keeps only every %d-th: some frames lack it", every,
                        ch.topic, n)
    W = build_graph(sc).containment_matrix()
    fidx = {fid: i for i, fid in enumerate(sc.follower_ids)}
    lidx = {lid: j for j, lid in enumerate(sc.leader_ids)}
    m, d = len(fidx), sc.dof
    ticks: dict[int, dict] = {}
    leaders: dict[int, np.ndarray] = {}
    for _topic, msg, _rec in wire_messages(rec):
        seq = msg.hdr.seq
        if seq % every or not isinstance(msg, (TickMsg, CmdMsg, StateMsg)):
            continue
        if isinstance(msg, StateMsg):
            if msg.agent_id in lidx:
                leaders.setdefault(seq, np.full((len(lidx), d), np.nan))[lidx[msg.agent_id]] = msg.q
            continue
        f = ticks.setdefault(seq, {"tau": np.zeros((m, d)), "mode": np.zeros(m, bool), "s": None})
        if isinstance(msg, TickMsg):
            f["t"], f["q"], f["dq"] = float(msg.t_s), np.asarray(msg.q, float), np.asarray(msg.dq, float)
            f["obstacles"] = np.asarray(msg.ob_p, float).reshape(-1, d)
        elif msg.agent_id in fidx:
            i = fidx[msg.agent_id]
            f["tau"][i] = msg.tau
            f["mode"][i] = msg.mode in ("qp", "slack", "brake")
            f.setdefault("fallback", np.zeros(m, bool))[i] = msg.mode == "brake"
            if f["s"] is None:
                f["s"] = np.full((m, len(msg.s)), np.nan)
            f["s"][i] = msg.s
    frames = []
    for seq in sorted(ticks):
        f = ticks[seq]
        if "q" not in f:
            continue
        lp = leaders.get(seq)
        if lp is not None and not np.isnan(lp).any():
            f["leaders"] = lp
            f["target"] = W @ lp
            f["err"] = np.linalg.norm(f["q"] - f["target"], axis=1)
        else:
            f["err"] = np.zeros(m)
        if f["s"] is None:
            f["s"] = np.zeros((m, 0))
        frames.append(f)
    return frames


def to_json(src: Path | str, dst: Path | str) -> int:
    """Convert a bus recording to JSON messages (after the run; for viewers that do not read msgpack).

    Every wire channel becomes message encoding ``json`` with the same schema, topic,
    metadata and times; payloads the codec rejects are left out; other channels are
    copied.  Returns the number of messages written.
    """
    from mcap.writer import Writer

    from .recover import read_mcap

    rec, dec = read_mcap(src), WireDecoder()
    n = 0
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="corral-to-json")
        sids = {sid: w.register_schema(name=s.name, encoding=s.encoding, data=s.data) for sid, s in rec.schemas.items()}
        cids = {cid: w.register_channel(topic=c.topic, message_encoding="json" if is_wire_channel(rec, cid)
                                        else c.message_encoding, schema_id=sids.get(c.schema_id, 0),
                                        metadata=dict(c.metadata)) for cid, c in rec.channels.items()}
        for m in rec.messages:
            ch = rec.channels[m.channel_id]
            data = m.data
            if is_wire_channel(rec, m.channel_id):
                msg = dec.decode(ch.message_encoding, m.data, ch.topic)
                if msg is None:
                    continue
                data = msgspec.json.encode(msg)
            w.add_message(channel_id=cids[m.channel_id], log_time=m.log_time, data=data, publish_time=m.publish_time,
                          sequence=m.sequence)
            n += 1
        for name, meta in rec.metadata.items():
            w.add_metadata(name, meta)
        w.add_metadata("corral.to_json", {"source": str(src), "complete": str(rec.complete)})
        w.finish()
    return n


def main(argv: list[str] | None = None) -> int:
    """``python -m corral.record.bus_reader IN.mcap --json OUT.mcap``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m corral.record.bus_reader", description=to_json.__doc__.split("\n")[0])
    p.add_argument("recording", help="a bus recording (DIR/recording.mcap)")
    p.add_argument("--json", required=True, metavar="OUT", help="the JSON copy to write")
    args = p.parse_args(argv)
    if not Path(args.recording).is_file():
        print(f"bus_reader: {args.recording}: no such file", file=sys.stderr)
        return 2
    n = to_json(args.recording, args.json)
    print(f"wrote {n} messages -> {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
