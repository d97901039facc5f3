"""The bus recorder node: subscribe to ``corral/<run>/**`` and write ``DIR/recording.mcap``.

Every key becomes one MCAP channel, message encoding ``msgpack``: the payload bytes
are written exactly as they came off the bus (no decode, no re-encode).  The
channel's schema (encoding ``jsonschema``, name ``corral.wire.<Type>``) is
``msgspec.json.schema`` of its :mod:`wire.messages` type, which describes the
msgpack value as well (a msgspec struct has the same shape in both: a map with the
``kind`` tag first, the header an array ``[sender, incarnation, seq, t_send]``).
A reader turns the bytes into messages with :mod:`wire.codec` after the run
(:mod:`corral.record.bus_reader`).

The subscription is a ring the main loop drains every :data:`POLL_S` into one batch of raw
payloads for the writer thread.  The writer thread reads the header only
(:mod:`corral.record.stamper`: the kind, the header, ``t_s`` of a tick and ``what`` of a ctl
message; msgspec skips the vectors without building them), for the log time -- the
simulation time of the message (``TickMsg.t_s``, else ``hdr.seq * dt``) -- and the publish
time, the sender's wall clock ``hdr.t_send``.
A payload that is not msgpack, not a message, or of a kind not carried on its key
(the handshake's probes on the command keys) is counted and not written; full
validation is the reader's (:class:`wire.codec.Codec`).

Decimation (``--decimate KEY=N``, :func:`parse_decimate`) keeps, on the matching
keys (Zenoh key expressions relative to ``corral/<run>/``), the messages whose
``hdr.seq`` is a multiple of N -- aligned across keys, so every kept tick has all
its messages.  What was skipped is counted per rule and stated in the file's
``corral.bus`` metadata record and in the metadata (``decimate``) of each
decimated channel.  :data:`DEFAULT_DECIMATE` is what keeps a 900 s paper run
under 60 MB; ``--decimate none`` records every message.

Run by hand (or by the launcher)::

    python -m corral.record.bus_recorder --run RUN --out DIR [--scenario DIR/scenario.toml] --connect tcp/...

It declares the liveliness token ``corral/<run>/alive/recorder`` once subscribed (a
launcher waits for it before starting the run) and stops on SIGINT/SIGTERM, or
shortly after a ``ctl`` stop/abort message.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any, Sequence

import msgspec
import zenoh

from runtime.dataflow import recorder_flow
from wire.keys import Keys
from wire.scenario import Scenario

from .bus_reader import WIRE_SCHEMA_PREFIX, frames_from_bus, wire_type_for_key
from .mcap_recorder import McapRecorder, Msg, json_schema
from .segments import CappedFile, note_event, segment_path
from .stamper import DEFAULT_DECIMATE, RECORD_MAX_BYTES, WirePeek, WireStamper, parse_decimate

__all__ = ["BusRecorder", "WireStamper", "WirePeek", "wire_type_for_key", "frames_from_bus", "recorder_command",
           "parse_decimate", "main", "WIRE_SCHEMA_PREFIX", "DEFAULT_DECIMATE", "RECORD_MAX_BYTES", "BUS_QUEUE_SIZE"]

log = logging.getLogger("corral.record.bus")

#: queue items (one per received message) the writer thread may fall behind by: ~20 s of a
#: paper run (~3 k messages/s) -- a 900 s run on the loaded 2-core box dropped 4 382
#: messages in one burst with McapRecorder's default of 4096 (items are ~300 B each)
BUS_QUEUE_SIZE = 1 << 16
#: the subscription's ring (messages held between two polls; ~10 s of a 50-follower swarm at 50 Hz)
RING = 1 << 16
#: how often the recorder's main loop hands what arrived to the writer thread, seconds
POLL_S = 0.02


class BusRecorder:
    """Record every message of run ``run_id`` from a Zenoh session.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    out : Path
        ``out / "recording.mcap"`` is written.
    dt : float
        Control period (log time of tick-stamped messages = seq * dt).
    scenario : Scenario or None
        Stored as the ``corral/<run>/meta/scenario`` message (replay needs it).
    decimate : sequence of (key expression, N)
        See :class:`WireStamper`.  Default: none (every message).
    recorder_kw : dict
        Passed to :class:`McapRecorder` (``queue_size`` default :data:`BUS_QUEUE_SIZE`).
    """

    def __init__(self, session: Any, run_id: str, out: Path, dt: float, scenario: Scenario | None = None,
                 decimate: Sequence[tuple[str, int]] = (), segment: int = 0, **recorder_kw: Any) -> None:
        recorder_kw.setdefault("queue_size", BUS_QUEUE_SIZE)
        self.run_id = run_id
        self.out, self.segment, self.rotation = Path(out), segment, 0
        self.scenario = scenario
        self._kw = recorder_kw
        self.stamper = WireStamper(run_id, dt, decimate)
        self.stop_seen = self.stamper.stop_seen
        self.received = 0
        self.skipped = 0
        self.ring_full = 0  # polls that found the ring full
        self.disk_full_events = 0
        self._routes: dict[str, tuple[type, str, int, str] | None] = {}
        self.recorder = self._open()
        # a ring the main loop drains every POLL_S, not a callback per message: the swarm's ~100 messages a
        # tick cost the recorder one hand-over a poll instead of a GIL acquisition and a wake-up each; a ring,
        # not a FIFO, so that a stalled recorder drops its oldest input instead of blocking the bus
        flow = recorder_flow(Keys(run_id))  # the run's dataflow: everything of the run in, nothing out
        (everything,) = flow.subs
        self._sub = session.declare_subscriber(everything.key, zenoh.handlers.RingChannel(RING))
        # after the subscription: whoever waits for corral/<run>/alive/recorder knows nothing is missed
        self._token = session.liveliness().declare_token(flow.token)

    def _open(self) -> McapRecorder:
        """A recorder on this segment's next file (a capped stream: see :mod:`corral.record.segments`)."""
        path = segment_path(self.out, self.segment, self.rotation)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = CappedFile(path) if "stream" not in self._kw else None
        kw = dict(self._kw)
        kw.setdefault("stream", self.stream)
        rec = McapRecorder(path, **kw)
        rec.on_failure = lambda exc: note_event(self.out, "write_failed", path=str(path), error=str(exc))
        self._meta(rec)
        return rec

    def disk_full(self) -> None:
        """The disk is full (emulated: SIGUSR1): from now on every write of the file fails with ENOSPC."""
        if self.stream is not None:
            self.stream.full = True
            self.disk_full_events += 1

    def space_back(self) -> None:
        """Space is back (SIGUSR2): finish with the refused file, go on in the next segment file."""
        if self.recorder.failed is None and not (self.stream and self.stream.full):
            return
        old, old_stream = self.recorder, self.stream
        self.rotation += 1
        self._routes = {}  # channels are registered again in the new file
        self.recorder = self._open()
        note_event(self.out, "new_segment", path=str(self.recorder.path))
        old.close()
        if old_stream is not None:
            old_stream.close()

    def _meta(self, rec: McapRecorder) -> None:
        scenario, run_id, out = self.scenario, self.run_id, self.out
        if scenario is not None:
            from corral.viz.rerun_sink import barrier_labels, recording_id_for

            from .frames import ScenarioInfo, scenario_builtins

            topic = f"corral/{run_id}/meta/scenario"
            rec.add_channel(topic, "corral.ScenarioInfo", json_schema(ScenarioInfo))
            rec.publish(topic, ScenarioInfo(
                run=run_id, recording_id=recording_id_for(out), barriers=barrier_labels(scenario),
                delay_classes=[dc.name or f"class{i}" for i, dc in enumerate(scenario.delay_class)],
                scenario=scenario_builtins(scenario)), 0)
        # built on the writer thread after the last message, so the counts are final
        rec.add_metadata("corral.bus", self.stamper.metadata)

    def _route(self, key: str) -> tuple[type, str, int, str] | None:
        route = self.stamper.route(key)
        if route is not None:
            typ, _kind, n, _rule = route
            self.recorder.add_channel(key, WIRE_SCHEMA_PREFIX + typ.__name__, json_schema(typ),
                                      {"decimate": str(n)} if n > 1 else {}, message_encoding="msgpack")
        return route

    def poll(self) -> int:
        """Hand every sample the subscription holds to the writer thread, as one batch; returns how many."""
        batch = []
        n = 0
        while (sample := self._sub.try_recv()) is not None:
            n += 1
            item = self._take(sample)
            if item is not None:
                batch.append(item)
        if n >= RING:  # the ring was full: the oldest messages may have been dropped (the recorder stalled)
            self.ring_full += 1
            log.warning("the subscription's ring was full (%d messages): some may have been dropped", n)
        if batch:
            self.received += len(batch)
            self.recorder.submit(partial(self._stamp_all, batch), len(batch))
        return len(batch)

    def _take(self, sample: Any) -> tuple[str, tuple[type, str, int, str], bytes] | None:
        key = str(sample.key_expr)
        try:
            route = self._routes[key]
        except KeyError:
            route = self._routes[key] = self._route(key)
        if route is None:
            self.skipped += 1
            return None
        return key, route, sample.payload.to_bytes()

    def _stamp_all(self, batch: list[tuple[str, tuple[type, str, int, str], bytes]]) -> list[Msg]:
        """On the writer thread: the header peek of every message of a batch (see :meth:`WireStamper.stamp`)."""
        stamp = self.stamper.stamp
        return [m for key, route, data in batch for m in stamp(key, route, data)]

    def close(self) -> dict[str, int]:
        """Stop listening, finish the file; returns the counters."""
        try:
            self.poll()  # what arrived since the last poll
        except zenoh.ZError as exc:
            log.debug("last poll: %s", exc)
        for handle in (self._token, self._sub):
            try:
                handle.undeclare()
            except zenoh.ZError as exc:  # the session is closed already: nothing left to undeclare
                log.debug("undeclare: %s", exc)
        stats = self.recorder.close().as_dict()
        if self.stream is not None:
            self.stream.close()
        stats["disk_full_events"] = self.disk_full_events
        stats.update(self.stamper.codec.counts())
        stats["skipped_keys"] = self.skipped
        stats["ring_full"] = self.ring_full
        stats["skipped_other_kind"] = self.stamper.other_kind
        stats["decimated"] = sum(self.stamper.decimated.values())
        return stats


def recorder_command(run_id: str, out: Path | str, connect: str, log_level: str = "INFO", *,
                     decimate: Sequence[str] | None = None) -> list[str]:
    """The argv a launcher runs to record ``corral/<run_id>/**`` into ``out/recording.mcap``.

    Parameters
    ----------
    run_id : str
    out : Path or str
        Run directory (its ``scenario.toml`` is stored in the recording).
    connect : str
        Zenoh endpoint of the world, e.g. ``tcp/127.0.0.1:7447``.
    log_level : str
    decimate : sequence of str or None
        ``KEY=N`` rules (see :func:`parse_decimate`; ``["none"]`` records every message);
        None: the recorder's :data:`DEFAULT_DECIMATE`.

    Returns
    -------
    list of str
        Start it before the nodes, wait for the liveliness token
        ``corral/<run_id>/alive/recorder``; it exits by itself about 1 s after the
        world's ``ctl`` stop (or on SIGTERM).
    """
    argv = [sys.executable, "-m", "corral.record.bus_recorder", "--run", run_id, "--out", str(out),
            "--connect", connect, "--log-level", log_level]
    for rule in decimate or ():
        argv += ["--decimate", rule]
    return argv


def build_parser() -> argparse.ArgumentParser:
    from runtime.bus import add_bus_arguments

    p = argparse.ArgumentParser(prog="python -m corral.record.bus_recorder", description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="run id (the <run> of corral/<run>/**)")
    p.add_argument("--out", required=True, help="run directory (recording.mcap is written there)")
    p.add_argument("--scenario", help="scenario (TOML, or the launcher's resolved JSON) stored in the recording "
                   "(default: OUT/scenario.toml)")
    p.add_argument("--dt", type=float, help="control period (default: the scenario's)")
    p.add_argument("--decimate", action="append", metavar="KEY=N",
                   help="keep every N-th tick (hdr.seq %% N == 0) of the keys matching KEY (a key expression "
                        "relative to corral/<run>/, e.g. 'agent/*/state=10'; repeatable or comma-separated; "
                        f"'none' records everything; default: {','.join(DEFAULT_DECIMATE)})")
    p.add_argument("--max-s", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument("--segment", type=int, default=0,
                   help="write recording.<N>.mcap (a restarted recorder: the earlier segments stay as they are)")
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority for the recorder's threads when allowed (0: the normal policy; a "
                        "realtime run with FIFO loops gives it one below them)")
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        decimate = parse_decimate(args.decimate if args.decimate is not None else DEFAULT_DECIMATE)
    except ValueError as exc:
        print(f"bus_recorder: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    from runtime.bus import bus_conf_from_args, open_session
    from wire.scenario import ScenarioError, load_scenario

    out = Path(args.out)
    sc = None
    path = Path(args.scenario) if args.scenario else out / "scenario.toml"
    if path.is_file():
        try:
            if path.suffix == ".json":  # scenario.resolved.json of the launcher (overrides applied)
                try:
                    sc = msgspec.json.decode(path.read_bytes(), type=Scenario)
                except msgspec.DecodeError as exc:
                    raise ScenarioError(f"{path}: {exc}") from None
            else:
                sc = load_scenario(path)
        except ScenarioError as exc:
            log.warning("scenario %s unusable: %s", path, exc)
    dt = args.dt or (sc.run.control_period_s if sc is not None else None)
    if dt is None:
        print("bus_recorder: need --dt or a scenario", file=sys.stderr)
        return 2
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    session = open_session(bus_conf_from_args(args))
    if args.rt_priority > 0:  # after the session: its threads exist and get it too
        from runtime.clock import set_realtime_priority

        set_realtime_priority(args.rt_priority)
    rec = BusRecorder(session, args.run, out, dt, sc, decimate=decimate, segment=args.segment)
    # corral soak's emulated full disk: SIGUSR1 the disk is full, SIGUSR2 the space is back
    disk = {"full": threading.Event(), "back": threading.Event()}
    signal.signal(signal.SIGUSR1, lambda *_: disk["full"].set())
    signal.signal(signal.SIGUSR2, lambda *_: disk["back"].set())
    t0 = time.monotonic()
    while not done.wait(POLL_S):
        rec.poll()
        if disk["full"].is_set():
            disk["full"].clear()
            rec.disk_full()
        if disk["back"].is_set():
            disk["back"].clear()
            rec.space_back()
        if rec.stop_seen.is_set():
            time.sleep(1.0)  # the last reports are still on their way
            break
        if args.max_s is not None and time.monotonic() - t0 > args.max_s:
            break
    stats = rec.close()
    session.close()
    log.info("bus recorder: %s", stats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
