"""Derived impossibility: a follower whose reachable free space closes (the pre-run check).

``impossible`` must follow from a bound, not from a violation.  For each follower this
computes an over-approximation of the set of positions it can occupy outside every
danger set, on a grid, over the run:

* speed bound from rest (every follower starts at rest): with ``K = dq^T M dq / 2``,
  ``K' = dq^T (tau - G)`` for every Euler-Lagrange model (``M' - 2C`` is skew), so
  ``d sqrt(K)/dt <= F / sqrt(2 lambda_min(M))`` with ``F = sqrt(d) tau_max + G0`` and
  ``|dq| <= F t / lambda_min(M) = F minv_max t`` -- whatever the controller does, for
  every model of the parameter box (agent.safety.margins.ModelBounds);
* the reachable cells R(t + dt) = dilate(R(t), displacement bound over [t, t + dt])
  intersected with the cells that may be free somewhere during [t, t + dt] (a cell
  counts as free if any point of it is outside every disc at t, padded by how far the
  obstacle moves in dt, and inside every half-plane);
* the dilation may jump over thin obstacles, and grows R by at least one cell per step
  (a point on a cell's border is in the next cell too): R is a superset of the truly
  reachable set.

If R becomes empty, no controller can keep that follower safe: the scenario is
impossible, with the time and the place where its free space closed.  If R reaches the
grid's border the follower is taken to be able to escape (no claim).  Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from wire.expr import Expr
from wire.scenario import Scenario

__all__ = ["Closure", "reachable_closure", "obstacle_paths", "start_in_danger", "closure_reason"]


@dataclass(frozen=True)
class Closure:
    """Where and when a follower's reachable free space became empty."""

    follower: int
    t_s: float
    where: tuple[float, float]


def reachable_closure(q0: np.ndarray, paths: np.ndarray, ts: np.ndarray, radii: np.ndarray, speed: np.ndarray,
                      con_a: np.ndarray, con_b: np.ndarray, accel_bound: float, cell: float = 0.1,
                      extent: float = 30.0) -> tuple[float, tuple[float, float]] | None:
    """(t, place) at which the reachable free cells of a follower starting at rest at ``q0`` vanish, or None.

    ``paths`` (no, n, 2) obstacle centres at the times ``ts`` (n,); ``speed`` (no,) their
    speed bounds; ``con_a, con_b`` the half-planes a.q <= b; ``accel_bound`` the bound
    ``F minv_max`` of the follower's speed growth (|dq| <= accel_bound t).  The grid is a
    square of half-width ``extent`` around ``q0``, cells of side ``cell``.
    """
    n = int(math.ceil(2.0 * extent / cell))
    xs = q0[0] - extent + cell * (np.arange(n) + 0.5)
    ys = q0[1] - extent + cell * (np.arange(n) + 0.5)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pad = cell / math.sqrt(2.0)  # centre to corner: any point of the cell
    static = np.ones_like(X, dtype=bool)
    for a, b in zip(con_a, con_b):
        na = float(np.hypot(*a))
        static &= (b - a[0] * X - a[1] * Y) / na > -pad
    R = np.zeros_like(static)
    i0, j0 = int((q0[0] - xs[0]) / cell + 0.5), int((q0[1] - ys[0]) / cell + 0.5)
    R[i0, j0] = True
    last = (float(q0[0]), float(q0[1]))
    for k in range(1, ts.size):
        dt = float(ts[k] - ts[k - 1])
        free = static.copy()
        for o in range(paths.shape[0]):
            grow = float(speed[o]) * dt
            cx, cy = paths[o, k]
            free &= np.hypot(X - cx, Y - cy) - radii[o] > -(pad + grow)
        # displacement over [t_{k-1}, t_k] at most the speed bound at t_k times dt; + 1 cell: a point on a
        # cell's border is in its neighbour too (so R also grows by one cell per step: still a superset)
        steps = int(math.ceil(accel_bound * float(ts[k]) * dt / cell)) + 1
        if steps >= n:
            return None  # the bound covers the whole grid in one step: no claim
        R = binary_dilation(R, structure=np.ones((3, 3), dtype=bool), iterations=steps) & free
        if not R.any():
            return float(ts[k]), last
        if R[0, :].any() or R[-1, :].any() or R[:, 0].any() or R[:, -1].any():
            return None  # may leave the grid
        ii, jj = np.nonzero(R)
        last = (float(xs[ii].mean()), float(ys[jj].mean()))
    return None


# -- the scenario-level claims both pre-run checks make (agent.safety.checks, agent.safety.certificate) --
def obstacle_paths(sc: Scenario, ts: np.ndarray) -> np.ndarray:
    """(no, len(ts), d) the obstacles' centres at the times ``ts``."""
    return np.stack([np.stack([Expr(e).jet_array(ts)[0] for e in ob.position], axis=1) for ob in sc.obstacle]) \
        if sc.obstacle else np.zeros((0, ts.size, sc.dof))


def start_in_danger(sc: Scenario) -> str | None:
    """The first follower that starts inside a danger set (no controller can help it), or None."""
    p0 = obstacle_paths(sc, np.zeros(1))[:, 0, :]
    for fo in sc.follower:
        q0 = np.asarray(fo.q0, float)
        for i, ob in enumerate(sc.obstacle):
            if np.linalg.norm(q0 - p0[i]) <= ob.radius:
                return f"follower {fo.id} starts inside {ob.name or f'ob{ob.id}'}"
        for j, con in enumerate(sc.constraint):
            if float(np.dot(con.a, q0)) >= con.b:
                return f"follower {fo.id} starts outside {con.name or f'c{j + 1}'}"
    return None


def closure_reason(sc: Scenario, accel_bound: float, speed: np.ndarray, step_s: float = 1.0) -> str | None:
    """The first follower whose reachable free space closes (:func:`reachable_closure`, every ``step_s``),
    with ``accel_bound`` the speed growth from rest every plant of the box obeys, or None (no claim)."""
    if sc.dof != 2 or not sc.obstacle:
        return None
    ts = np.arange(0.0, sc.run.duration_s + 1e-9, step_s)
    paths = obstacle_paths(sc, ts)
    radii = np.array([ob.radius for ob in sc.obstacle])
    con_a = np.array([c.a for c in sc.constraint], dtype=float).reshape(-1, 2)
    con_b = np.array([c.b for c in sc.constraint], dtype=float)
    for fo in sc.follower:
        hit = reachable_closure(np.asarray(fo.q0, float), paths, ts, radii, speed, con_a, con_b, accel_bound)
        if hit is not None:
            t, (x, y) = hit
            return (f"follower {fo.id} cannot stay outside the danger sets after t = {t:.1f} s: its reachable "
                    f"free space (|dq| <= {accel_bound:.3g} t from rest) closes near ({x:.1f}, {y:.1f})")
    return None
