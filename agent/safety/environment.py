"""What the reference planner knows of the world: disc obstacles on known paths and half-planes.

:class:`Environment` is built once per scenario (:meth:`Environment.from_scenario`) and is
read-only afterwards.  It holds

* the discs: radius ``R_k``, the centre path ``p_k(t)`` (the scenario's expressions) and a
  rigorous speed bound ``|p_k'(t)| <= speed_k`` over the run (interval arithmetic on the
  expressions' derivatives, :func:`wire.interval.expr_bounds`);
* the half-planes ``a_j . q <= b_j`` normalised to ``|a_j| = 1``, so ``b_j - a_j . q`` is the
  Euclidean clearance;
* a table of every moving centre at the times ``i * dt_table`` (``dt_table`` = the control
  period over ``sub_per_tick``), from the start to the end of the run plus ``tail_s``.  The
  planner's knots and its verification samples lie on this grid (they are aligned to control
  ticks), so it reads exact positions by index instead of evaluating expressions on the hot
  path (one scalar evaluation costs ~0.7 us, a vectorised jet ~70 us per call).

Everything is a pure function of the scenario: the same file gives the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wire.expr import Expr
from wire.interval import expr_bounds
from wire.scenario import Scenario

__all__ = ["Environment"]


@dataclass(frozen=True, eq=False)
class Environment:
    """Discs on known paths and normalised half-planes (see the module docstring).

    Attributes
    ----------
    radii : ndarray (no,)
        Danger radius ``R_k`` of every disc.
    paths : tuple of tuple of Expr
        Centre path of every disc, one expression per coordinate.
    static : ndarray (no,) of bool
        Discs whose centre never moves (constant expressions).
    speed : ndarray (no,)
        Rigorous upper bound of ``|p_k'(t)|`` over ``[0, duration_s + tail_s]`` (0 when static).
    con_a : ndarray (nc, d)
        Unit normals of the half-planes ``con_a . q <= con_b``.
    con_b : ndarray (nc,)
        Offsets, scaled with the normals.
    duration_s : float
        Run duration.
    period_s : float
        Control period ``T``.
    sub_per_tick : int
        Table samples per control period.
    table : ndarray (n_table, no, d)
        Centre of every disc at ``i * dt_table`` (static discs repeated).
    starts : ndarray (nf, d)
        Followers' initial positions.
    leader_paths : tuple of tuple of Expr
        The leaders' paths (for the region of interest).
    """

    radii: np.ndarray
    paths: tuple[tuple[Expr, ...], ...]
    static: np.ndarray
    speed: np.ndarray
    con_a: np.ndarray
    con_b: np.ndarray
    duration_s: float
    period_s: float
    sub_per_tick: int
    table: np.ndarray
    starts: np.ndarray
    leader_paths: tuple[tuple[Expr, ...], ...]

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_scenario(cls, sc: Scenario, sub_per_tick: int = 2, tail_s: float = 30.0) -> "Environment":
        """Build the environment of a validated scenario.

        Parameters
        ----------
        sc : Scenario
            A validated scenario (``wire.scenario.load_scenario``).
        sub_per_tick : int
            Table samples per control period (the verification samples' spacing is
            ``period_s / sub_per_tick``).
        tail_s : float
            The table and the speed bounds extend this long past the run's end (a plan
            committed near the end reaches beyond it).
        """
        d = sc.dof
        period_s = float(sc.run.control_period_s)
        horizon_s = float(sc.run.duration_s) + float(tail_s)
        radii = np.array([ob.radius for ob in sc.obstacle], dtype=float)
        paths = tuple(tuple(Expr(e) for e in ob.position) for ob in sc.obstacle)
        static = np.array([all(e.is_constant for e in p) for p in paths], dtype=bool)
        speed = np.zeros(len(paths))
        for k, p in enumerate(paths):
            if not static[k]:
                # |p'| <= sqrt(sum_i sup |p_i'|^2): rigorous from the per-coordinate interval bounds
                speed[k] = math.sqrt(sum(expr_bounds(e, horizon_s, tol=1e-4)["dsup"] ** 2 for e in p))
        sub = max(int(sub_per_tick), 1)
        n_table = int(math.ceil(horizon_s / (period_s / sub))) + 1
        ts = np.arange(n_table) * (period_s / sub)
        table = np.empty((n_table, len(paths), d))
        for k, p in enumerate(paths):
            for i, e in enumerate(p):
                table[:, k, i] = e(0.0) if static[k] else e.jet_array(ts)[0]
        if sc.constraint:
            a = np.array([c.a for c in sc.constraint], dtype=float).reshape(-1, d)
            b = np.array([c.b for c in sc.constraint], dtype=float)
            norm = np.linalg.norm(a, axis=1)
            con_a, con_b = a / norm[:, None], b / norm
        else:
            con_a, con_b = np.zeros((0, d)), np.zeros(0)
        starts = np.array([f.q0 for f in sc.follower], dtype=float).reshape(-1, d)
        leaders = tuple(tuple(Expr(e) for e in ld.position) for ld in sc.leader)
        return cls(radii, paths, static, speed, con_a, con_b, float(sc.run.duration_s), period_s, sub,
                   table, starts, leaders)

    # -- queries -------------------------------------------------------------------------
    @property
    def n_obstacles(self) -> int:
        return int(self.radii.shape[0])

    @property
    def dt_table(self) -> float:
        """Spacing of the position table (s)."""
        return self.period_s / self.sub_per_tick

    def index_of(self, t: float) -> int:
        """The table index of a time on the table's grid (ticks and sub-ticks)."""
        return int(round(t / self.dt_table))

    def positions_at(self, idx: np.ndarray) -> np.ndarray:
        """Centres (n, no, d) at the table indices ``idx`` (beyond the table: exact evaluation)."""
        idx = np.asarray(idx, dtype=np.int64)
        n_table = self.table.shape[0]
        if idx.size == 0 or (int(idx.max()) < n_table and int(idx.min()) >= 0):
            return self.table[idx]
        return self.positions(idx * self.dt_table)

    def positions(self, ts: np.ndarray) -> np.ndarray:
        """Centres (n, no, d) at arbitrary times ``ts`` (exact evaluation of the paths)."""
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        d = self.table.shape[2]
        out = np.empty((ts.size, self.n_obstacles, d))
        for k, p in enumerate(self.paths):
            for i, e in enumerate(p):
                out[:, k, i] = e(0.0) if self.static[k] else e.jet_array(ts)[0]
        return out

    def clearance(self, q: np.ndarray, ts: np.ndarray) -> np.ndarray:
        """Euclidean clearance (n, no + nc) of points ``q`` (n, d) at times ``ts`` (n,).

        Discs: ``|q - p_k(t)| - R_k``; half-planes: ``b_j - a_j . q`` (unit normals).
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        p = self.positions(ts)
        disc = np.linalg.norm(q[:, None, :] - p, axis=2) - self.radii[None, :]
        half = self.con_b[None, :] - q @ self.con_a.T
        return np.concatenate([disc, half], axis=1)

    def region(self, pad: float, step_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box (lo, hi) of the followers' starts, the leaders' and the discs' paths, padded.

        The paths are sampled every ``step_s``; the discs count with their radius, and the pad
        covers the motion between samples (``speed * step_s / 2``) and the follower's reach.
        """
        ts = np.arange(0.0, self.duration_s + step_s, step_s)
        pts = [self.starts]
        for path in self.leader_paths:
            pts.append(np.stack([e.jet_array(ts)[0] for e in path], axis=1))
        lo = np.min(np.concatenate(pts), axis=0)
        hi = np.max(np.concatenate(pts), axis=0)
        p = self.positions(ts)
        if self.n_obstacles:
            grow = self.radii + self.speed * step_s / 2.0
            lo = np.minimum(lo, np.min(p - grow[None, :, None], axis=(0, 1)))
            hi = np.maximum(hi, np.max(p + grow[None, :, None], axis=(0, 1)))
        return lo - pad, hi + pad
