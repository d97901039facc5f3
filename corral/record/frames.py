"""The in-process run's logical bus messages, recorded to ``DIR/recording.mcap``.

The in-process transport has no bus, so the frame hook records the messages the
multi-process transport would carry, one channel per key::

    corral/<run>/meta/scenario          ScenarioInfo   (once, log time 0)
    corral/<run>/agent/<id>/state       FollowerState  per recorded tick
    corral/<run>/agent/<id>/cmd         FollowerCommand
    corral/<run>/world/leaders          LeaderStates
    corral/<run>/world/obstacles        ObstacleStates
    corral/<run>/net/delay              LinkDelays

Each channel declares the JSON schema of its struct (``msgspec.json.schema``),
encoding ``json``.  :func:`frames_from_recovered` turns a recording back into the
frame dictionaries of the run (the input of :class:`corral.viz.RerunSink`).
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import msgspec
import numpy as np

from wire.jsonsafe import json_safe
from wire.scenario import Scenario, upgrade_layout

from .mcap_recorder import McapRecorder, Msg, json_schema
from .recover import Recovered

__all__ = [
    "ScenarioInfo",
    "FollowerState",
    "FollowerCommand",
    "LeaderStates",
    "ObstacleStates",
    "LinkDelays",
    "McapFrameSink",
    "run_key",
    "topics_for",
    "frames_from_recovered",
    "scenario_from_recovered",
    "scenario_builtins",
    "scenario_from_builtins",
]


class ScenarioInfo(msgspec.Struct, kw_only=True):
    """Static description of the run: the scenario and the column order of ``s``."""

    run: str
    recording_id: str
    barriers: list[str]
    delay_classes: list[str]
    scenario: dict


class FollowerState(msgspec.Struct, kw_only=True):
    """One follower at one recorded tick (true state, estimates, safety values)."""

    t: float
    id: int
    q: list[float]
    dq: list[float]
    target: list[float]
    err: float
    s: list[float]
    filter_active: bool
    theta_hat: list[float]


class FollowerCommand(msgspec.Struct, kw_only=True):
    """The torque a follower applied at one recorded tick."""

    t: float
    id: int
    tau: list[float]


class LeaderStates(msgspec.Struct, kw_only=True):
    """Positions of all leaders (rows in the order of ``ids``)."""

    t: float
    ids: list[int]
    q: list[list[float]]


class ObstacleStates(msgspec.Struct, kw_only=True):
    """Positions and danger radii of all obstacles."""

    t: float
    names: list[str]
    q: list[list[float]]
    radius: list[float]


class LinkDelays(msgspec.Struct, kw_only=True):
    """Current delay (s) of every delay class."""

    t: float
    names: list[str]
    delay: list[float]


_SCHEMAS = {
    "state": FollowerState,
    "cmd": FollowerCommand,
    "leaders": LeaderStates,
    "obstacles": ObstacleStates,
    "delay": LinkDelays,
    "scenario": ScenarioInfo,
}


def scenario_builtins(sc: Scenario) -> dict:
    """The scenario as JSON-safe builtins (read back with :func:`scenario_from_builtins`)."""
    return json_safe(msgspec.to_builtins(sc))  # type: ignore[return-value]


def scenario_from_builtins(data: dict) -> Scenario:
    """Inverse of :func:`scenario_builtins` (strings such as "inf" become floats again); the
    scenario of an earlier recording is read in today's layout (:func:`wire.scenario.upgrade_layout`)."""
    upgrade_layout(data, drop_removed=True)
    return msgspec.convert(data, Scenario, strict=False)


def run_key(out_dir: Path | str) -> str:
    """A key-safe run name from the run directory name."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", Path(out_dir).resolve().name) or "run"


def topics_for(sc: Scenario, run: str) -> dict[str, tuple[str, type]]:
    """Every topic of an in-process run -> (schema name, struct type)."""
    out: dict[str, tuple[str, type]] = {f"corral/{run}/meta/scenario": ("corral.ScenarioInfo", ScenarioInfo)}
    for fid in sc.follower_ids:
        out[f"corral/{run}/agent/{fid}/state"] = ("corral.FollowerState", FollowerState)
        out[f"corral/{run}/agent/{fid}/cmd"] = ("corral.FollowerCommand", FollowerCommand)
    out[f"corral/{run}/world/leaders"] = ("corral.LeaderStates", LeaderStates)
    out[f"corral/{run}/world/obstacles"] = ("corral.ObstacleStates", ObstacleStates)
    out[f"corral/{run}/net/delay"] = ("corral.LinkDelays", LinkDelays)
    return out


class McapFrameSink:
    """A frame sink (``frame``/``close``) that records each frame as bus messages.

    Parameters
    ----------
    sc : Scenario
    out_dir : Path
        ``out_dir / name`` is written.
    recording_id : str
        The run's shared recording id (stored in the scenario message).
    name : str
    **recorder_kw
        Passed to :class:`McapRecorder` (queue_size, chunk_size, compression, ...).
    """

    def __init__(self, sc: Scenario, out_dir: Path, recording_id: str, name: str = "recording.mcap",
                 **recorder_kw: object) -> None:
        from corral.viz.rerun_sink import barrier_labels

        self.sc = sc
        self.run = run_key(out_dir)
        self.fids = list(sc.follower_ids)
        self.lids = list(sc.leader_ids)
        self.names = barrier_labels(sc)
        self.ob_names = self.names[: len(sc.obstacle)]
        self.radii = [float(o.radius) for o in sc.obstacle]
        self.class_names = [dc.name or f"class{i}" for i, dc in enumerate(sc.delay_class)]
        self.recorder = McapRecorder(Path(out_dir) / name, **recorder_kw)  # type: ignore[arg-type]
        self.topics = topics_for(sc, self.run)
        for topic, (schema_name, typ) in self.topics.items():
            self.recorder.add_channel(topic, schema_name, json_schema(typ))
        self.per_frame = 2 * len(self.fids) + 3
        info = ScenarioInfo(run=self.run, recording_id=recording_id, barriers=self.names,
                            delay_classes=self.class_names, scenario=scenario_builtins(sc))
        self.recorder.publish(f"corral/{self.run}/meta/scenario", info, 0)
        self.recorder.add_metadata("corral.run", {"run": self.run, "recording_id": recording_id,
                                                  "filter": sc.safety.filter, "barrier": sc.safety.barrier})

    def frame(self, frame: dict) -> None:
        """Queue one recorded tick (a snapshot; encoding happens on the writer thread)."""
        snap = {k: (v if isinstance(v, float) else np.array(v)) for k, v in frame.items()}
        pub = time.time_ns()
        self.recorder.submit(lambda: self._expand(snap, pub), self.per_frame)

    def _expand(self, f: dict, pub: int) -> list[Msg]:
        """The messages of one frame; keys other than t and q are optional (the world node sends fewer)."""
        t = float(f["t"])
        ns = int(round(t * 1e9))
        r = f"corral/{self.run}"
        q = np.asarray(f["q"], dtype=float)
        m, d = q.shape[0], q.shape[1]

        def rows(key: str, width: int) -> np.ndarray:
            return np.asarray(f[key], dtype=float).reshape(m, -1) if key in f else np.zeros((m, width))

        dq, target, tau = rows("dq", d), rows("target", d), rows("tau", d)
        s, th = rows("s", 0), rows("theta_hat", 0)
        err = np.asarray(f["err"], dtype=float).ravel() if "err" in f else np.linalg.norm(q - target, axis=1)
        mode = np.asarray(f.get("mode", np.zeros(m)), dtype=bool).ravel()
        out: list[Msg] = []
        for i, fid in enumerate(self.fids[:m]):
            st = FollowerState(t=t, id=fid, q=q[i].tolist(), dq=dq[i].tolist(), target=target[i].tolist(),
                               err=float(err[i]), s=s[i].tolist(), filter_active=bool(mode[i]),
                               theta_hat=th[i].tolist())
            out.append((f"{r}/agent/{fid}/state", st, ns, pub))
            out.append((f"{r}/agent/{fid}/cmd", FollowerCommand(t=t, id=fid, tau=tau[i].tolist()), ns, pub))
        leaders = np.asarray(f.get("leaders", np.zeros((0, d))), dtype=float).reshape(-1, d)
        out.append((f"{r}/world/leaders", LeaderStates(t=t, ids=self.lids[: len(leaders)], q=leaders.tolist()),
                    ns, pub))
        obst = np.asarray(f.get("obstacles", np.zeros((0, d))), dtype=float).reshape(-1, d)
        out.append((f"{r}/world/obstacles", ObstacleStates(t=t, names=self.ob_names[: len(obst)], q=obst.tolist(),
                                                           radius=self.radii[: len(obst)]), ns, pub))
        delay = np.asarray(f.get("delay", []), dtype=float).ravel()
        out.append((f"{r}/net/delay", LinkDelays(t=t, names=self.class_names[: len(delay)], delay=delay.tolist()),
                    ns, pub))
        return out

    def close(self) -> None:
        """Finish ``recording.mcap``."""
        self.recorder.close()


def scenario_from_recovered(rec: Recovered) -> tuple[Scenario, dict]:
    """The Scenario stored in a recording's ``meta/scenario`` message and the message itself."""
    for m in rec.messages:
        if rec.topic_of(m).endswith("/meta/scenario"):
            info = msgspec.json.decode(m.data)
            return scenario_from_builtins(info["scenario"]), info
    raise ValueError("recording has no corral/<run>/meta/scenario message")


def frames_from_recovered(rec: Recovered, sc: Scenario) -> list[dict]:
    """Rebuild the run's frames (sorted by time) from the recorded messages.

    Frames missing a follower's state (cut off or dropped) are skipped.
    """
    fidx = {fid: i for i, fid in enumerate(sc.follower_ids)}
    m, d = len(fidx), sc.dof
    by_t: dict[int, dict] = {}

    def fr(ns: int) -> dict:
        if ns not in by_t:
            by_t[ns] = {"t": ns / 1e9, "q": np.full((m, d), np.nan), "dq": np.zeros((m, d)),
                        "target": np.full((m, d), np.nan), "err": np.full(m, np.nan), "s": None,
                        "mode": np.zeros(m, dtype=bool), "tau": np.zeros((m, d)), "theta_hat": None}
        return by_t[ns]

    for msg in rec.messages:
        topic = rec.topic_of(msg)
        kind = topic.rsplit("/", 1)[-1]
        if kind not in _SCHEMAS or kind == "scenario":
            continue
        body = msgspec.json.decode(msg.data)
        f = fr(msg.log_time)
        if kind == "state":
            i = fidx.get(int(body["id"]))
            if i is None:
                continue
            f["q"][i], f["dq"][i], f["target"][i] = body["q"], body["dq"], body["target"]
            f["err"][i], f["mode"][i] = body["err"], body["filter_active"]
            if f["s"] is None:
                f["s"] = np.full((m, len(body["s"])), np.nan)
                f["theta_hat"] = np.zeros((m, len(body["theta_hat"])))
            f["s"][i], f["theta_hat"][i] = body["s"], body["theta_hat"]
        elif kind == "cmd" and int(body["id"]) in fidx:
            f["tau"][fidx[int(body["id"])]] = body["tau"]
        elif kind == "leaders":
            f["leaders"] = np.asarray(body["q"], dtype=float)
        elif kind == "obstacles":
            f["obstacles"] = np.asarray(body["q"], dtype=float).reshape(-1, d)
        elif kind == "delay":
            f["delay"] = np.asarray(body["delay"], dtype=float)
    frames = []
    for ns in sorted(by_t):
        f = by_t[ns]
        if np.isnan(f["q"]).any() or f["s"] is None:
            continue
        frames.append(f)
    return frames
