"""``corral replay DIR/recording.mcap``: replay a recording into Rerun, or onto the bus.

* default: rebuild the run's frames from the recording (an in-process recording
  or a bus recording) and log them with the same :class:`corral.viz.RerunSink`
  as a live run; ``--viewer spawn|connect`` streams to a viewer, and the
  ``.rrd`` is always written next to the recording (``recording.rrd``).
* ``--bus``: republish the recorded wire messages on Zenoh under their keys,
  paced by their log (simulation) time divided by ``--speed``: the recorded msgpack
  bytes as they are (a recording of an older version, JSON, is re-encoded).

A recording cut off by SIGKILL is replayed up to its last complete chunk.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import uuid
from pathlib import Path

__all__ = ["main", "replay_to_rerun", "replay_to_bus"]

log = logging.getLogger("corral.replay")


def replay_to_rerun(mcap: Path, viewer: str = "none", url: str | None = None, rrd: Path | None = None,
                    every: int = 10) -> dict:
    """Log the frames of ``mcap`` into a Rerun recording.

    Parameters
    ----------
    mcap : Path
    viewer : {"none", "spawn", "connect"}
    url : str or None
    rrd : Path or None
        Output file (default: next to the recording, ``<stem>.rrd``).
    every : int
        Tick stride for bus recordings (a multiple of their channels' decimation).

    Returns
    -------
    dict
        ``frames``, ``rrd``, ``complete`` (the recording was finished), ``messages``.
    """
    from corral.record.bus_reader import frames_from_bus, is_bus_recording
    from corral.record.frames import frames_from_recovered, scenario_from_recovered
    from corral.record.recover import read_mcap
    from corral.viz.rerun_sink import RerunSink

    rec = read_mcap(mcap)
    sc, info = scenario_from_recovered(rec)
    bus = is_bus_recording(rec)
    frames = frames_from_bus(rec, sc, every) if bus else frames_from_recovered(rec, sc)
    rrd = rrd or mcap.with_suffix(".rrd")
    rid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"corral-replay:{info.get('recording_id', '')}:{mcap.resolve()}"))
    sink = RerunSink(sc, rrd.parent, viewer, url, recording_id=rid, rrd_name=rrd.name, threaded=False)
    for f in frames:
        sink.frame(f)
    sink.close()
    return {"frames": len(frames), "rrd": rrd, "complete": rec.complete, "messages": len(rec.messages),
            "source": "bus" if bus else "inproc"}


def replay_to_bus(mcap: Path, args: argparse.Namespace) -> int:
    """Republish the wire messages of ``mcap`` on Zenoh; returns the exit status."""
    from corral.record.bus_reader import WireDecoder, is_wire_channel
    from corral.record.recover import read_mcap
    from runtime.bus import bus_conf_from_args, open_session
    from wire.codec import encode

    rec = read_mcap(mcap)
    wire = [m for m in rec.messages if is_wire_channel(rec, m.channel_id)]
    if not wire:
        print(f"corral replay: {mcap} holds no bus messages (an in-process recording); nothing to republish",
              file=sys.stderr)
        return 2
    wire.sort(key=lambda m: (m.log_time, m.publish_time))
    dec = WireDecoder()
    session = open_session(bus_conf_from_args(args))
    try:
        pubs: dict[str, object] = {}
        sent = 0
        t0_wall, t0_log = time.monotonic(), wire[0].log_time
        for m in wire:
            topic = rec.channels[m.channel_id].topic
            due = t0_wall + (m.log_time - t0_log) / 1e9 / args.speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            encoding = rec.channels[m.channel_id].message_encoding
            if encoding == "msgpack":
                data = m.data  # the wire bytes as recorded
            else:  # a JSON recording of an older version
                msg = dec.decode(encoding, m.data, topic)
                if msg is None:
                    continue
                data = encode(msg)
            pub = pubs.get(topic)
            if pub is None:
                pub = pubs[topic] = session.declare_publisher(topic)
            pub.put(data)  # type: ignore[attr-defined]
            sent += 1
        print(f"republished {sent} messages on {len(pubs)} keys")
    finally:
        session.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral replay", description="Replay DIR/recording.mcap into Rerun or onto the bus.")
    p.add_argument("recording", help="an MCAP file written by corral (DIR/recording.mcap)")
    p.add_argument("--viewer", choices=["spawn", "connect", "none"], default="none",
                   help="stream to a spawned viewer, to --viewer-url, or none (the .rrd is written anyway)")
    p.add_argument("--viewer-url", default=None, help="Rerun gRPC URL for --viewer connect")
    p.add_argument("--out", default=None, help="the .rrd to write (default: next to the recording)")
    p.add_argument("--every", type=int, default=10,
                   help="tick stride for bus recordings (default 10; a multiple of the recording's decimation)")
    p.add_argument("--bus", action="store_true", help="republish the recorded messages on Zenoh instead")
    p.add_argument("--speed", type=float, default=1.0, help="--bus: replay speed factor (default 1 = realtime)")
    p.add_argument("--log-level", default="WARNING")
    from runtime.bus import add_bus_arguments

    add_bus_arguments(p)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    mcap = Path(args.recording)
    if not mcap.is_file():
        print(f"corral replay: {mcap}: no such file", file=sys.stderr)
        return 2
    if args.bus:
        if not args.speed > 0:
            print("corral replay: --speed must be > 0", file=sys.stderr)
            return 2
        return replay_to_bus(mcap, args)
    try:
        res = replay_to_rerun(mcap, args.viewer, args.viewer_url, Path(args.out) if args.out else None, args.every)
    except ValueError as exc:
        print(f"corral replay: {mcap}: {exc}", file=sys.stderr)
        return 2
    note = "" if res["complete"] else " (recording was cut off: replayed up to its last complete chunk)"
    print(f"replayed {res['frames']} frames from {res['messages']} {res['source']} messages -> {res['rrd']}{note}")
    return 0
