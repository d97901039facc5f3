"""The close of one tick, the same for every transport: targets, errors, metrics, recording.

Each tick k (t = k dt) of a run has four phases (``docs/architecture.md``); the first
three differ by transport (in one process, or across processes on the bus), the
fourth does not: with every follower's torque, filter mode and safety values for
tick k in hand, :meth:`TickCore.close` computes the containment targets (17) and
errors, feeds the run metrics, records every ``record_every``-th tick with one set
of keys (:data:`KEYS`), hands the frame to the live sink, and the caller then
integrates the plants.  The in-process runner (:mod:`corral.inproc`) and the world
process (:mod:`world.loop`) both call it, so with the lockstep clock they write the
same ``timeseries.npz``, bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from netem.schedule import DelaySchedule
from netem.topology import build_links, class_schedules
from plant.barriers import Geometry, geometry_of
from plant.free_set import free_set_distance
from plant.graph import build_graph
from runtime.metrics import Metrics
from wire.derived import barrier_names
from wire.scenario import Scenario
from world.spool import FrameSpool

_NS_MAX = 2**62  # larger than any step time (146 years), inside int64

__all__ = ["TickCore", "KEYS", "ACTIVE_MODES", "true_s"]

#: the keys of every recorded frame and of ``timeseries.npz``, in this order
KEYS = ("t", "q", "dq", "target", "leaders", "obstacles", "s", "err", "tau", "mode", "fallback", "theta_hat",
        "delay")
#: filter modes in which a barrier row shaped the torque (recorded as ``mode`` = True)
ACTIVE_MODES = ("qp", "slack", "brake")
#: ticks between recorded frames unless the caller says otherwise
RECORD_EVERY = 10
#: ticks between samples of the containment error's lower bound (plant.free_set; fixed, so the
#: summary does not depend on the recording rate)
BOUND_EVERY = 10


def true_s(q: np.ndarray, ob_p: np.ndarray, geom: Geometry) -> np.ndarray:
    """s_k of every follower and barrier at once (m, nb): |q - p|^2 - r^2, then b - a.q."""
    diff = q[:, None, :] - ob_p[None, :, :]
    s_ob = np.einsum("ijk,ijk->ij", diff, diff) - geom.radii[None, :] ** 2
    return np.concatenate([s_ob, geom.con_b[None, :] - q @ geom.con_a.T], axis=1)


class TickCore:
    """Phase 4 of every tick: what the run measures and records.

    Parameters
    ----------
    sc : Scenario
        The run's scenario (follower order, graph, barriers, delay classes).
    record_every : int
        Record every this many ticks (tick 0 included).
    on_frame : callable, optional
        Receives every recorded frame (one tick's value per key of :data:`KEYS`): the live sink.
    schedules : dict, optional
        Delay-class schedules T_a(t) for the recorded ``delay`` (default: built from ``sc``).
    spool_dir : Path, optional
        Spool the recorded frames to this directory (:mod:`world.spool`) instead of keeping them in memory.
    """

    def __init__(self, sc: Scenario, record_every: int = RECORD_EVERY,
                 on_frame: Callable[[dict], None] | None = None,
                 schedules: dict[int, DelaySchedule] | None = None, spool_dir: Path | None = None) -> None:
        if record_every < 1:
            raise ValueError(f"record_every must be >= 1, got {record_every}")
        self.dt = sc.run.control_period_s
        self.W = build_graph(sc).containment_matrix()
        self.names = barrier_names(sc)
        self.geom = geometry_of(sc)
        self.metrics = Metrics(list(sc.follower_ids), self.names, self.dt)
        self.schedules = schedules if schedules is not None else class_schedules(build_links(sc))
        self._classes = sorted(self.schedules)
        self.record_every = record_every
        self.on_frame = on_frame
        # in memory, or spooled to disk in chunks (a long realtime run: memory bounded)
        self.frames = FrameSpool(list(KEYS), spool_dir)

    def delays(self, t: float) -> list[float]:
        """T_a(t) of every delay class, in class order."""
        return [self.schedules[ci](t) for ci in self._classes]

    def close(self, k: int, q: np.ndarray, dq: np.ndarray, leaders_p: np.ndarray, obstacles_p: np.ndarray,
              s: np.ndarray, modes: list[str], tau: np.ndarray, theta_hat: np.ndarray) -> np.ndarray:
        """Measure and (every ``record_every`` ticks) record tick ``k``; returns the containment errors.

        ``q, dq`` (m, d) are the true states at t = k dt, ``s`` (m, nb) the safety values, ``modes``
        the filter modes, ``tau`` (m, d) the torques to be held over [t, t + dt], ``theta_hat`` (m, p)
        the estimates after the step.  Nothing is kept by reference: the caller may reuse its arrays.
        """
        t = k * self.dt
        target = self.W @ leaders_p
        err = np.linalg.norm(q - target, axis=1)
        self.metrics.observe(t, s, err, modes, tau, q)
        if k % BOUND_EVERY == 0 and target.shape[1] == 2:
            g = self.geom
            bound = free_set_distance(target, obstacles_p, g.radii, g.con_a, g.con_b)
            self.metrics.observe_bound(float(bound.max()), float(err.max()))
        if k % self.record_every == 0:
            frame = {
                "t": t, "q": q.copy(), "dq": dq.copy(), "target": target, "leaders": leaders_p.copy(),
                "obstacles": obstacles_p.copy(), "s": s.copy(), "err": err, "tau": tau.copy(),
                "mode": [mode in ACTIVE_MODES for mode in modes], "fallback": [mode == "brake" for mode in modes],
                "theta_hat": np.array(theta_hat, dtype=float), "delay": self.delays(t),
            }
            self.frames.append(frame)
            if self.on_frame is not None:
                self.on_frame(frame)
        return err

    def substeps(self, ts: np.ndarray, s: np.ndarray) -> None:
        """The true s (n, m, nb) at the plant's substep ends ``ts`` (n,) of the period just integrated."""
        if s.size:
            self.metrics.observe_substeps(ts, s)

    def timing(self, step_ns: int, qp_ns: int, stale: int) -> None:
        """One follower's step timing and stale inputs (the world counts only commands for their own tick)."""
        m = self.metrics
        # the values come off the wire in a real run: clamped into the typed arrays' range (an absurd
        # figure from a broken sender must not end the world)
        m.step_ns.append(min(max(int(step_ns), 0), _NS_MAX))
        if qp_ns:
            m.qp_ns.append(min(max(int(qp_ns), 0), _NS_MAX))
        m.stale += stale

    def series(self) -> dict[str, np.ndarray]:
        """The recording so far, one array per key of :data:`KEYS` (empty dict before the first frame)."""
        return self.frames.arrays()
