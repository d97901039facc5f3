"""What the scenario states about the environment's motion: sup speed, acceleration and jerk
of every obstacle's path, the leaders' speed and acceleration, and the delay bound phi.

Pure functions of a validated :class:`wire.scenario.Scenario`; both the follower's safety layer
and the world's late-command guard read them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wire.expr import Expr
from wire.scenario import Scenario

__all__ = ["MotionBounds", "obstacle_motion", "leader_speed", "leader_accel", "delay_bound"]


# -- the environment ---------------------------------------------------------------------
@dataclass(frozen=True)
class MotionBounds:
    """Per obstacle: sup speed, acceleration and jerk over the run (jets on a grid)."""

    speed: np.ndarray
    accel: np.ndarray
    jerk: np.ndarray


def _grid(duration_s: float, step_s: float = 0.05, n_max: int = 20001) -> np.ndarray:
    return np.linspace(0.0, duration_s, max(3, min(n_max, int(duration_s / step_s) + 1)))


def obstacle_motion(sc: Scenario) -> MotionBounds:
    """Speed, acceleration and jerk bounds of every obstacle's path.

    Speed and acceleration come from exact jets on a grid, the gap between
    samples covered by the next derivative (h/2 sup|next|); the jerk is the
    finite difference of the exact acceleration, padded the same way.
    """
    ts = _grid(sc.run.duration_s)
    h = float(ts[1] - ts[0])
    sp, ac, je = [], [], []
    for ob in sc.obstacle:
        jets = np.stack([Expr(e).jet_array(ts) for e in ob.position])  # (d, 3, n)
        v = np.linalg.norm(jets[:, 1, :], axis=0)
        a = np.linalg.norm(jets[:, 2, :], axis=0)
        j = np.linalg.norm(np.diff(jets[:, 2, :], axis=1), axis=0) / h
        jmax = float(j.max()) if j.size else 0.0
        sp.append(float(v.max()) + 0.5 * h * float(a.max()))
        ac.append(float(a.max()) + 0.5 * h * jmax)
        je.append(jmax * 1.05)
    return MotionBounds(np.array(sp), np.array(ac), np.array(je))


def leader_speed(sc: Scenario) -> float:
    """sup of the leaders' speeds over the run (the reference speed of a contained swarm)."""
    ts = _grid(sc.run.duration_s)
    best = 0.0
    for ld in sc.leader:
        jets = np.stack([Expr(e).jet_array(ts) for e in ld.position])
        best = max(best, float(np.linalg.norm(jets[:, 1, :], axis=0).max()))
    return best


def leader_accel(sc: Scenario) -> float:
    """sup of the leaders' accelerations over the run."""
    ts = _grid(sc.run.duration_s)
    best = 0.0
    for ld in sc.leader:
        jets = np.stack([Expr(e).jet_array(ts) for e in ld.position])
        best = max(best, float(np.linalg.norm(jets[:, 2, :], axis=0).max()))
    return best


def delay_bound(sc: Scenario) -> float:
    """phi: the largest age of a neighbour sample, schedule bound plus one control tick."""
    from wire.bounds import value_bound

    phi = 0.0
    for dc in sc.delay_class:
        phi = max(phi, value_bound(Expr(dc.delay_s), dc.noise_s, sc.run.duration_s)[1])
    dt = sc.run.control_period_s
    return max(phi, 0.0) + dt  # a sample is due at ceil(T/dt) >= 1 ticks after it was sent
