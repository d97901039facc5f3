"""What a soak shows: per fault (detected, min s, recovery, misses) and the run's invariants. Pure.

Inputs are what the run left behind, already read (:mod:`corral.soak.evidence` reads
them): the schedule, the world's recorded series (``t``, ``s``, ``err``), its
supervision timeline and per-second counts, every agent's detections and rejections,
the recorder's events, the RSS samples, the summary.  Nothing here reads a file or a
clock, so every rule below is tested on hand-made evidence.

How each kind is *detected* -- by the part of the system that must notice it, never by
the injector's own bookkeeping:

=============  ==================================================================
kill           the world's timeline: the follower ``lost`` (token gone) in the window
               (and, for the restart, ``rejoined`` later: ``rejoin_s``)
pause          agent: the world's command watchdog on that follower; leaders: the
               agents' ``gap``/``late`` detections on their in-links
loss           the agents' ``gap`` detections           partition  the same
delay_spike    the agents' ``late`` detections          duplicate  ``duplicate``
reorder        ``reorder`` (or ``gap``: a held-back copy overtaken)
clock_offset   the agents' ``clock`` (skewed ``t_send``) detections, or the world's on the
               follower's commands (a receiver that was killed since lost its counts)
garbage        codec rejections in the world and the agents during the window
disk_full      the recorder's ``write_failed`` event    recorder_kill  a new segment
=============  ==================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .schedule import Fault

__all__ = ["RECOVERY_ERR", "RSS_GROWTH_MB", "STALL_S", "Evidence", "fault_rows", "invariants"]

RECOVERY_ERR = 0.05  # containment error back below this: recovered
STALL_S = 3.0  # a process that makes no progress this long (outside its own fault) stalled
REJOIN_S = 30.0  # a restarted agent must have rejoined within this (it starts an interpreter)
RSS_GROWTH_MB = 100.0  # growth of any process's RSS after the warm-up beyond this is unbounded
DETECT_SLACK_S = 1.0  # a detection this long after the window still belongs to it (delays, reporting)

DETECTORS = {"loss": ("gap",), "partition": ("gap",), "delay_spike": ("late",), "duplicate": ("duplicate",),
             "reorder": ("reorder", "gap"), "clock_offset": ("clock",)}


@dataclass
class Evidence:
    """Everything a soak's verdict is drawn from (see the module docstring)."""

    faults: list[Fault]
    dt: float
    duration_s: float
    t: np.ndarray  # recorded frame times
    s: np.ndarray  # (frames, m, nb) safety values
    err: np.ndarray  # (frames, m) containment errors
    timeline: list[list] = field(default_factory=list)  # [tick, what, proc(, schedule tick)] of the world's supervision
    per_s: dict[str, dict[int, int]] = field(default_factory=dict)  # world: stale / brake / world_miss per second
    detections: dict[str, dict[int, int]] = field(default_factory=dict)  # agents: kind -> second -> count
    rejected_at: dict[int, int] = field(default_factory=dict)  # every node's rejections, tick block -> count
    recorder_events: list[dict] = field(default_factory=list)  # {t_sim, event}
    segments: list[dict] = field(default_factory=list)  # {path, messages, complete, error, nonfinite}
    rss: dict[str, list[list[float]]] = field(default_factory=dict)  # name -> [t_wall, mb, pid]
    summary: dict = field(default_factory=dict)
    progress_gap_s: float = 0.0
    garbage_puts: int = 0
    rss_from_wall: float = 0.0  # RSS growth counts from this wall time (the end of the warm-up)


def _window(e: Evidence, t0: float, t1: float) -> np.ndarray:
    return (e.t >= t0) & (e.t <= t1)


def _min(a: np.ndarray) -> float | None:
    return float(np.nanmin(a)) if a.size and np.isfinite(a).any() else None


def _count(per_s: dict[int, int], t0: float, t1: float) -> int:
    return int(sum(n for sec, n in per_s.items() if math.floor(t0) <= sec <= math.floor(t1)))


def _when(e: Evidence, entry: list) -> float:
    """When a timeline entry happened on the run's schedule (the faults' clock): its schedule tick if
    it has one (a world behind its clock notes a change at an earlier tick of its own), else its tick."""
    return (entry[3] if len(entry) > 3 else entry[0]) * e.dt


def _events(e: Evidence, what: str, proc: str, t0: float, t1: float) -> list[float]:
    return [t for x in e.timeline if x[1] == what and x[2] == proc and t0 <= (t := _when(e, x)) <= t1]


def detected(e: Evidence, f: Fault, t_next: float) -> bool:
    """Whether the part of the system that must notice ``f`` did (table in the module docstring)."""
    # from the start of the tick the fault fell in: a timeline entry is noted at its (schedule) tick, the
    # floor of its time, so a loss seen within the kill's own tick would read as before the kill (seen at
    # --speed 0.5, where a tick is 40 ms of wall time: killed at 16.167 s, noted lost at tick 808 = 16.16 s)
    t0, t1 = math.floor(f.t_start / e.dt) * e.dt, min(f.t_end + DETECT_SLACK_S, t_next)
    if f.kind == "kill":
        return bool(_events(e, "lost", f.target, t0, t1))
    if f.kind == "pause" and f.target.startswith("agent-"):
        before = [x[1] for x in e.timeline if x[2] == f.target and _when(e, x) < t0 and x[1].startswith("watchdog")]
        in_force = bool(before) and before[-1] == "watchdog_on"  # braked already (a starved machine): still braked
        return bool(_events(e, "watchdog_on", f.target, t0, t1) or _events(e, "lost", f.target, t0, t1) or in_force)
    if f.kind == "pause":  # the leaders: their followers see the gap (or the late burst) on their in-links
        return any(_count(e.detections.get(k, {}), t0, t1) for k in ("gap", "late"))
    if f.kind == "clock_offset" and _count(e.per_s.get("clock_skew", {}), t0, t1):
        return True  # the world saw the follower's commands stamped off its clock
    if f.kind in DETECTORS:
        return any(_count(e.detections.get(k, {}), t0, t1) for k in DETECTORS[f.kind])
    if f.kind == "garbage":
        k0, k1 = int(t0 / e.dt), int(t1 / e.dt)
        return sum(n for k, n in e.rejected_at.items() if k0 - 10 <= k <= k1) > 0
    if f.kind == "disk_full":
        return any(ev["event"] == "write_failed" and t0 <= ev["t_sim"] <= t1 for ev in e.recorder_events)
    if f.kind == "recorder_kill":  # the supervisor saw it die and a new segment started after the restart
        return any(seg.get("segment", 0) > 0 for seg in e.segments)
    return False


def fault_rows(e: Evidence) -> list[dict]:
    """One row per fault: soak.json's ``faults``."""
    rows = []
    err_max = e.err.max(axis=1) if e.err.size else np.zeros(0)
    s_min = e.s.reshape(len(e.t), -1).min(axis=1) if e.s.size else np.zeros(0)
    for i, f in enumerate(e.faults):
        t_next = e.faults[i + 1].t_start if i + 1 < len(e.faults) else e.duration_s
        during, after = _window(e, f.t_start, f.t_end), _window(e, f.t_end, t_next)
        recovery = None
        late = (e.t >= f.t_end) & (e.t <= t_next)
        if late.any():
            ok = np.flatnonzero(err_max[late] < RECOVERY_ERR)
            if ok.size:
                recovery = round(float(e.t[late][ok[0]] - f.t_end), 3)
        misses = sum(_count(e.per_s.get(k, {}), f.t_start, f.t_end) for k in ("stale", "world_miss"))
        row = {"kind": f.kind, "target": f.target, "t_start": f.t_start, "t_end": f.t_end,
               "detected": detected(e, f, t_next), "min_s_during": _min(s_min[during]),
               "min_s_after": _min(s_min[after]), "recovery_s": recovery, "misses_during": misses}
        if f.kind == "kill":
            back = _events(e, "rejoined", f.target, f.t_end, e.duration_s)
            row["rejoin_s"] = round(back[0] - f.t_end, 3) if back else None
        rows.append(row)
    return rows


def _stalls(e: Evidence) -> list[str]:
    """Followers braked by the command watchdog longer than STALL_S outside a fault on themselves."""
    own = [(f.target, f.t_start, f.t_end + STALL_S) for f in e.faults if f.kind in ("kill", "pause")]
    on: dict[str, float] = {}
    out = []
    for x in e.timeline:  # how long: the world's own ticks (the plant's time); whose fault: the schedule's
        what, proc, t = x[1], x[2], x[0] * e.dt
        if what == "watchdog_on":
            on[proc] = (t, _when(e, x))
        elif what == "watchdog_off" and proc in on:
            t0, t0_sched = on.pop(proc)
            if t - t0 > STALL_S and not any(p == proc and a <= t0_sched <= b for p, a, b in own):
                out.append(f"{proc} braked by the watchdog {t - t0:.1f} s from t = {t0:.1f} s")
    return out


def rss_growth(rss: dict[str, list[list[float]]], t_from: float = 0.0, skip: int = 0) -> dict[str, float]:
    """Per process: its last RSS sample minus its first one at or after the wall time ``t_from`` (the end
    of the warm-up: start-up allocations are not growth), ``skip`` samples later; per pid, the largest."""
    out: dict[str, float] = {}
    for name, samples in rss.items():
        by_pid: dict[float, list[float]] = {}
        for t, mb, pid in samples:
            if t >= t_from:
                by_pid.setdefault(pid, []).append(mb)
        growth = [v[-1] - v[min(skip, len(v) - 1)] for v in by_pid.values() if v]
        out[name] = round(max(growth), 2) if growth else 0.0
    return out


def invariants(e: Evidence, rows: list[dict]) -> tuple[dict[str, bool], list[str]]:
    """soak.json's ``invariants`` {name: ok} and ``violations`` (one line each, naming what broke)."""
    why: dict[str, list[str]] = {}
    s_min = _min(e.s) if e.s.size else None
    viol = e.summary.get("violations")
    why["s_positive"] = ([f"min s = {s_min:.4g} <= 0"] if s_min is not None and s_min <= 0 else []) + \
        ([f"the world counted {viol} safety violations"] if viol else []) + \
        (["no recorded safety values"] if s_min is None else [])
    finite = [f"non-finite {name} in the world's recording" for name, a in (("t", e.t), ("s", e.s), ("err", e.err))
              if a.size and not np.isfinite(a).all()]
    pf = e.summary.get("plant_faults") or {}
    if pf.get("ticks"):
        finite.append(f"the world braked non-finite/divergent plants {pf.get('followers')} for {pf['ticks']} ticks")
    finite += [f"{seg['path']}: {seg['nonfinite']} messages with NaN/inf from the run's own nodes"
               for seg in e.segments if seg.get("nonfinite_own")]
    why["finite"] = finite
    stalls = _stalls(e)
    world = ((e.summary.get("processes") or {}).get("world") or {}).get("stats") or {}
    # the world's own clock: a tick published this late, or a slip this long at once (the world missed its
    # deadline and paused simulated time, TickClock.slip), is a stalled plant simulator
    late_s = max((world.get("jitter_max_us") or 0.0) / 1e6, world.get("slip_max_s") or 0.0)
    if late_s > STALL_S:
        stalls.append(f"the world published a tick {late_s:.1f} s late")
    for r in rows:
        if r["kind"] == "kill" and (r.get("rejoin_s") is None or r["rejoin_s"] > REJOIN_S):
            back = "never" if r.get("rejoin_s") is None else f"only after {r['rejoin_s']} s"
            stalls.append(f"{r['target']} restarted at t = {r['t_end']} s but rejoined {back}")
    why["no_stall"] = stalls
    why["all_detected"] = [f"{r['kind']} on {r['target']} at t = {r['t_start']} s not detected"
                           for r in rows if not r["detected"]]
    growth = rss_growth(e.rss, e.rss_from_wall)
    why["rss_bounded"] = [f"{name} RSS grew {g:.0f} MB" for name, g in growth.items() if g > RSS_GROWTH_MB]
    why["recording_readable"] = [f"{seg['path']}: {seg.get('error') or 'no messages'}" for seg in e.segments
                                 if not seg.get("messages") or (seg.get("error") and not seg.get("torn_tail_ok"))]
    if not e.segments:
        why["recording_readable"].append("no recording segment")
    missing = [k for k in ("violations", "min_s", "containment_error", "status", "failure") if k not in e.summary]
    why["summary_complete"] = [f"summary.json lacks {', '.join(missing)}"] if missing else []
    ok = {name: not lines for name, lines in why.items()}
    return ok, [f"{name}: {line}" for name, lines in why.items() for line in lines]
