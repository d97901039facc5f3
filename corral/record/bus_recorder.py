"""The bus recorder node: subscribe to ``corral/<run>/**`` and write ``DIR/recording.mcap``.

Every key becomes one MCAP channel whose JSON schema is that of its wire message
type (``msgspec.json.schema`` of :mod:`wire.messages`), encoding ``json``.  The
Zenoh callback only queues the raw payload; decoding (:class:`wire.codec.Codec`,
msgpack) and re-encoding as JSON happen on the recorder's writer thread, so a slow
disk drops (and counts) messages instead of stalling the bus.

Log time is the simulation time of the message (``TickMsg.t_s``, else
``hdr.seq * dt``), publish time the sender's wall clock ``hdr.t_send``.

Run by hand (or by the launcher)::

    python -m corral.record.bus_recorder --run RUN --out DIR [--scenario DIR/scenario.toml] --connect tcp/...

It declares the liveliness token ``corral/<run>/alive/recorder`` once subscribed (a
launcher waits for it before starting the run) and stops on SIGINT/SIGTERM, or
shortly after a ``ctl`` stop/abort message.
:func:`frames_from_bus` rebuilds the run's frames from such a recording (for replay).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from wire.scenario import Scenario

from .mcap_recorder import McapRecorder, Msg, json_schema
from .recover import Recovered

__all__ = ["BusRecorder", "wire_type_for_key", "frames_from_bus", "recorder_command", "main", "WIRE_SCHEMA_PREFIX"]

log = logging.getLogger("corral.record.bus")

WIRE_SCHEMA_PREFIX = "corral.wire."


def wire_type_for_key(key: str) -> type | None:
    """The wire message type carried on ``key`` (None for keys the recorder skips)."""
    from wire.messages import CmdMsg, CtlMsg, ReportMsg, StateMsg, TickMsg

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
    recorder_kw : dict
        Passed to :class:`McapRecorder`.
    """

    def __init__(self, session: Any, run_id: str, out: Path, dt: float, scenario: Scenario | None = None,
                 **recorder_kw: Any) -> None:
        from wire.codec import Codec

        self.run_id = run_id
        self.dt = float(dt)
        self.codec = Codec()
        self.recorder = McapRecorder(Path(out) / "recording.mcap", **recorder_kw)
        self.stop_seen = threading.Event()
        self.received = 0
        self.skipped = 0
        self.other_kind = 0
        if scenario is not None:
            from corral.viz.rerun_sink import barrier_labels, recording_id_for

            from .frames import ScenarioInfo, scenario_builtins

            topic = f"corral/{run_id}/meta/scenario"
            self.recorder.add_channel(topic, "corral.ScenarioInfo", json_schema(ScenarioInfo))
            self.recorder.publish(topic, ScenarioInfo(
                run=run_id, recording_id=recording_id_for(out), barriers=barrier_labels(scenario),
                delay_classes=[dc.name or f"class{i}" for i, dc in enumerate(scenario.delay_class)],
                scenario=scenario_builtins(scenario)), 0)
        self._sub = session.declare_subscriber(f"corral/{run_id}/**", self._on_sample)
        # after the subscription: whoever waits for corral/<run>/alive/recorder knows nothing is missed
        self._token = session.liveliness().declare_token(f"corral/{run_id}/alive/recorder")

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        typ = wire_type_for_key(key)
        if typ is None:
            self.skipped += 1
            return
        self.received += 1
        if not self.recorder.has_channel(key):
            self.recorder.add_channel(key, WIRE_SCHEMA_PREFIX + typ.__name__, json_schema(typ))
        data = sample.payload.to_bytes()
        self.recorder.submit(lambda: self._convert(key, typ, data), 1)

    def _convert(self, key: str, typ: type, data: bytes) -> list[Msg]:
        """Decode on the writer thread; re-encode as JSON with sim-time / send-time stamps."""
        from wire.messages import CtlMsg, TickMsg

        msg = self.codec.decode(data, where=key)
        if msg is None:
            return []
        if not isinstance(msg, typ):  # e.g. the handshake's ctl probes on the cmd keys: not part of the record
            self.other_kind += 1
            return []
        log_ns = int(round((msg.t_s if isinstance(msg, TickMsg) else msg.hdr.seq * self.dt) * 1e9))
        if isinstance(msg, CtlMsg) and msg.what in ("stop", "abort"):
            self.stop_seen.set()
        return [(key, msgspec.json.encode(msg), max(log_ns, 0), int(msg.hdr.t_send * 1e9))]

    def close(self) -> dict[str, int]:
        """Stop listening, finish the file; returns the counters."""
        for handle in (self._token, self._sub):
            try:
                handle.undeclare()
            except zenoh.ZError as exc:  # the session is closed already: nothing left to undeclare
                log.debug("undeclare: %s", exc)
        stats = self.recorder.close().as_dict()
        stats.update(self.codec.counts())
        stats["skipped_keys"] = self.skipped
        stats["skipped_other_kind"] = self.other_kind
        return stats


def frames_from_bus(rec: Recovered, sc: Scenario, every: int = 10) -> list[dict]:
    """Frames (every ``every`` ticks) from a bus recording: world ticks, commands, leader states."""
    from agent.graph import build_graph

    W = build_graph(sc).containment_matrix()
    fidx = {fid: i for i, fid in enumerate(sc.follower_ids)}
    lidx = {lid: j for j, lid in enumerate(sc.leader_ids)}
    m, d = len(fidx), sc.dof
    ticks: dict[int, dict] = {}
    leaders: dict[int, np.ndarray] = {}
    for msg in rec.messages:
        topic = rec.topic_of(msg)
        typ = wire_type_for_key(topic)
        if typ is None:
            continue
        body = msgspec.json.decode(msg.data)
        seq = int(body["hdr"][2])
        if seq % every:
            continue
        f = ticks.setdefault(seq, {"tau": np.zeros((m, d)), "mode": np.zeros(m, bool), "s": None})
        kind = body.get("kind")
        if kind == "tick":
            f["t"], f["q"], f["dq"] = float(body["t_s"]), np.asarray(body["q"], float), np.asarray(body["dq"], float)
            f["obstacles"] = np.asarray(body["ob_p"], float).reshape(-1, d)
        elif kind == "cmd" and body["agent_id"] in fidx:
            i = fidx[body["agent_id"]]
            f["tau"][i] = body["tau"]
            f["mode"][i] = body["mode"] in ("qp", "slack", "brake")
            f.setdefault("fallback", np.zeros(m, bool))[i] = body["mode"] == "brake"
            if f["s"] is None:
                f["s"] = np.full((m, len(body["s"])), np.nan)
            f["s"][i] = body["s"]
        elif kind == "state" and body["agent_id"] in lidx:
            leaders.setdefault(seq, np.full((len(lidx), d), np.nan))[lidx[body["agent_id"]]] = body["q"]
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


def recorder_command(run_id: str, out: Path | str, connect: str, log_level: str = "INFO") -> list[str]:
    """The argv a launcher runs to record ``corral/<run_id>/**`` into ``out/recording.mcap``.

    Parameters
    ----------
    run_id : str
    out : Path or str
        Run directory (its ``scenario.toml`` is stored in the recording).
    connect : str
        Zenoh endpoint of the world, e.g. ``tcp/127.0.0.1:7447``.
    log_level : str

    Returns
    -------
    list of str
        Start it before the nodes, wait for the liveliness token
        ``corral/<run_id>/alive/recorder``; it exits by itself about 1 s after the
        world's ``ctl`` stop (or on SIGTERM).
    """
    return [sys.executable, "-m", "corral.record.bus_recorder", "--run", run_id, "--out", str(out),
            "--connect", connect, "--log-level", log_level]


def build_parser() -> argparse.ArgumentParser:
    from corral.runtime.bus import add_bus_arguments

    p = argparse.ArgumentParser(prog="python -m corral.record.bus_recorder", description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="run id (the <run> of corral/<run>/**)")
    p.add_argument("--out", required=True, help="run directory (recording.mcap is written there)")
    p.add_argument("--scenario", help="scenario (TOML, or the launcher's resolved JSON) stored in the recording "
                   "(default: OUT/scenario.toml)")
    p.add_argument("--dt", type=float, help="control period (default: the scenario's)")
    p.add_argument("--max-s", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument("--log-level", default="INFO")
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    from corral.runtime.bus import bus_conf_from_args, open_session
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
    rec = BusRecorder(session, args.run, out, dt, sc)
    t0 = time.monotonic()
    while not done.wait(0.2):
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
