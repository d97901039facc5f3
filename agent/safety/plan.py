"""The reference plan: a double integrator with piecewise-constant acceleration, its QP and its check.

A :class:`Plan` starts at ``(r0, v0)`` at ``t0`` and holds ``acc[k]`` on ``[t0 + k h, t0 + (k+1) h)``;
``h = step_ticks * T`` so the acceleration is constant over every control period.  After the last
knot it rests at its terminal point (the QP makes ``v_N = 0``, :func:`verify` checks it).

:class:`PlanQP` is the convex plan problem over the knots (sparse, non-condensed: variables
``(a_k, r_{k+1}, v_{k+1})`` per stage, the dynamics as equalities), solved with PIQP:

    min  sum_k w |r_k - g_k|^2 + w_a |a_k|^2
    s.t. exact double-integrator steps,
         a_k and v_k in regular octagons inscribed in the discs a_max, v_max
             (square bounds on the variables plus two diagonal rows each),
         n_k . (r_k - p(t_k)) >= R + margin + delta_k    (tangent half-plane at the previous plan's point),
         a . r_k <= b - margin - v_max h / 2             (state half-planes),
         r_N in the haven cell chosen before the solve, v_N = 0.

The tangent rows are sound: ``|x| >= n . x`` for a unit ``n``, so a knot meeting its row has
clearance at least ``margin + delta_k``; ``delta_k = (v_max + speed_k) h / 2`` covers the motion
between knots (both the plan and the disc move at most that far from the nearest knot).

:func:`verify` is the check the commit rule relies on; it is independent of the QP's rows:
every table sample of ``[t0, t_end]`` (spacing ``T / sub_per_tick``) with the padding
``(|v|_max on the interval + speed_k) dt / 2``, the octagon bounds, ``v_N = 0`` and the terminal
point in a haven from ``t_end`` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import piqp
import scipy.sparse as sp

from .environment import Environment
from .havens import HavenMap

__all__ = ["Plan", "PlanParams", "PlanQP", "PlanSolution", "verify", "rest_plan", "PIQP_STATUS"]

PIQP_STATUS = {
    piqp.PIQP_SOLVED: "solved",
    piqp.PIQP_MAX_ITER_REACHED: "max_iter",
    piqp.PIQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    piqp.PIQP_DUAL_INFEASIBLE: "dual_infeasible",
    piqp.PIQP_NUMERICS: "numerics",
    piqp.PIQP_UNSOLVED: "unsolved",
    piqp.PIQP_INVALID_SETTINGS: "invalid_settings",
}

#: the octagon inscribed in a disc: its edges lie at cos(pi/8) of the radius
OCT = math.cos(math.pi / 8.0)
#: a rest at the end is "v_N = 0" up to this (units/s); the tube sees at most this jump
REST_TOL = 1e-9
#: relative slack of the bound checks (the solver's tolerance)
BOUND_TOL = 1e-6


@dataclass(frozen=True)
class PlanParams:
    """Plan shape and bounds.

    Attributes
    ----------
    step_ticks : int
        Control ticks per knot interval (``h = step_ticks * T``).
    horizon : int
        Number of knot intervals N.
    replan_ticks : int
        Ticks between replans; a multiple of ``step_ticks`` so every plan's knots lie on one
        grid (the previous plan, shifted, is then a feasible point of the next QP).
    v_max, a_max : float
        Bounds of ``|r'|`` and ``|r''|`` (2-norms).
    margin : float
        Inflation of every barrier (the tube radius rho plus extra).
    w_acc : float
        Weight of ``|a_k|^2`` relative to the tracking cost.
    """

    step_ticks: int = 5
    horizon: int = 20
    replan_ticks: int = 5
    v_max: float = 1.0
    a_max: float = 2.0
    margin: float = 0.5
    w_acc: float = 1e-3

    def __post_init__(self) -> None:
        if self.step_ticks < 1 or self.horizon < 1 or self.replan_ticks < 1:
            raise ValueError("step_ticks, horizon and replan_ticks must be positive")
        if self.replan_ticks % self.step_ticks:
            raise ValueError("replan_ticks must be a multiple of step_ticks (knots on one grid)")
        if not (self.v_max > 0.0 and self.a_max > 0.0 and self.margin >= 0.0):
            raise ValueError("v_max, a_max must be positive and margin nonnegative")


@dataclass(frozen=True, eq=False)
class Plan:
    """A committed or candidate reference plan (module docstring).

    Attributes
    ----------
    t0 : float
        Start time (a control tick).
    h : float
        Knot spacing (s).
    r0, v0 : ndarray (d,)
        State at ``t0``.
    acc : ndarray (N, d)
        Acceleration on each knot interval.
    """

    t0: float
    h: float
    r0: np.ndarray
    v0: np.ndarray
    acc: np.ndarray

    def __post_init__(self) -> None:
        # the knots are read every tick: integrate them once
        h = self.h
        v = np.vstack([self.v0, self.v0 + h * np.cumsum(self.acc, axis=0)])
        dr = h * v[:-1] + 0.5 * h * h * self.acc
        r = np.vstack([self.r0, self.r0 + np.cumsum(dr, axis=0)])
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_v", v)

    @property
    def n(self) -> int:
        return int(self.acc.shape[0])

    @property
    def t_end(self) -> float:
        return self.t0 + self.n * self.h

    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (N + 1, d) at the knots (exact integration of the accelerations)."""
        return self._r, self._v  # type: ignore[attr-defined]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ``(r, r', r'')`` at time ``t`` (before ``t0``: the start; after the end: at rest)."""
        r, v = self.knots()
        s = (t - self.t0) / self.h
        if s >= self.n:
            return r[-1].copy(), np.zeros_like(self.v0), np.zeros_like(self.v0)
        k = max(int(math.floor(s)), 0)
        tau = max(t - (self.t0 + k * self.h), 0.0)
        a = self.acc[k]
        return r[k] + v[k] * tau + 0.5 * a * tau * tau, v[k] + a * tau, a.copy()

    def sample_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (n, d) at many times (vectorised :meth:`sample`)."""
        r, v = self.knots()
        ts = np.asarray(ts, dtype=float)
        s = (ts - self.t0) / self.h
        k = np.clip(np.floor(s).astype(np.int64), 0, self.n - 1)
        tau = np.clip(ts - (self.t0 + k * self.h), 0.0, self.h)[:, None]
        a = self.acc[k]
        pos = r[k] + v[k] * tau + 0.5 * a * tau * tau
        vel = v[k] + a * tau
        after = s >= self.n
        pos[after] = r[-1]
        vel[after] = 0.0
        return pos, vel

    def state(self) -> np.ndarray:
        """Flat float array (t0, h, r0, v0, acc) for digests."""
        return np.concatenate([[self.t0, self.h], self.r0, self.v0, self.acc.ravel()])


def rest_plan(t0: float, h: float, q: np.ndarray, n: int) -> Plan:
    """The plan that rests at ``q`` from ``t0`` on."""
    q = np.asarray(q, dtype=float)
    return Plan(float(t0), float(h), q.copy(), np.zeros_like(q), np.zeros((n, q.size)))


@dataclass(frozen=True)
class PlanSolution:
    """What one QP solve returned: the candidate plan (None on failure) and the solver's word."""

    plan: Plan | None
    status: str
    iterations: int
    #: disc rows in the problem (the discs that can bind over the horizon)
    rows: int


class PlanQP:
    """The plan QP of the module docstring, for one follower (d = 2).

    The rows are the octagons' diagonals, then the half-planes and the discs that can bind over
    the horizon (:meth:`near`).  The sparsity pattern depends only on that near set, so while it
    stays the same every solve only updates values (PIQP's ``update``); when it changes the
    solver is set up anew (a disc entering or leaving range, rare).

    Parameters
    ----------
    env : Environment
        Discs and half-planes.
    params : PlanParams
        Horizon, bounds, margin.
    max_iter : int
        PIQP iteration cap (fixed: the same inputs give the same bits).
    """

    def __init__(self, env: Environment, params: PlanParams, max_iter: int = 100) -> None:
        self.env = env
        self.params = params
        self.h = h = params.step_ticks * env.period_s
        N = params.horizon
        self.nv = nv = 6 * N  # stage k (0-based): a_k (2), r_{k+1} (2), v_{k+1} (2)
        self._ia = 6 * np.arange(N)
        self._ir = 6 * np.arange(N) + 2  # r_{k+1}
        self._iv = 6 * np.arange(N) + 4  # v_{k+1}
        # cost: w_acc |a|^2 + |r - g|^2 (+ a tiny weight on v: P positive definite)
        pdiag = np.full(nv, 1e-8)
        for i in range(2):
            pdiag[self._ia + i] = 2.0 * params.w_acc
            pdiag[self._ir + i] = 2.0
        self._P = sp.diags(pdiag, format="csc")
        # dynamics: r_{k+1} - r_k - h v_k - h^2/2 a_k = 0, v_{k+1} - v_k - h a_k = 0, then v_N = 0
        ar: list[int] = []
        ac: list[int] = []
        av: list[float] = []
        row = 0
        for k in range(N):
            for i in range(2):
                ar += [row, row]; ac += [self._ir[k] + i, self._ia[k] + i]; av += [1.0, -0.5 * h * h]
                if k:
                    ar += [row, row]; ac += [self._ir[k - 1] + i, self._iv[k - 1] + i]; av += [-1.0, -h]
                row += 1
            for i in range(2):
                ar += [row, row]; ac += [self._iv[k] + i, self._ia[k] + i]; av += [1.0, -h]
                if k:
                    ar += [row]; ac += [self._iv[k - 1] + i]; av += [-1.0]
                row += 1
        for i in range(2):
            ar += [row]; ac += [self._iv[N - 1] + i]; av += [1.0]
            row += 1
        self._A = sp.csc_matrix((av, (ar, ac)), shape=(row, nv))
        self._b = np.zeros(row)
        self._xl = np.full(nv, -np.inf)
        self._xu = np.full(nv, np.inf)
        for i in range(2):
            self._xl[self._ia + i] = -OCT * params.a_max
            self._xu[self._ia + i] = OCT * params.a_max
            self._xl[self._iv + i] = -OCT * params.v_max
            self._xu[self._iv + i] = OCT * params.v_max
        # delta_k per disc: the plan and the disc each move at most (speed) h / 2 from the nearest knot
        self._delta = (params.v_max + env.speed) * h / 2.0
        self._key: tuple[tuple[int, ...], tuple[int, ...]] | None = None
        self.solver = piqp.SparseSolver()
        self._max_iter = int(max_iter)
        #: solves that had to set the solver up anew (the near set changed)
        self.setups = 0

    def _settings(self) -> None:
        st = self.solver.settings
        st.verbose = False
        st.compute_timings = False
        st.max_iter = self._max_iter
        st.eps_abs = 1e-8
        st.eps_rel = 1e-9

    def _pattern(self, discs: tuple[int, ...], halfs: tuple[int, ...]) -> None:
        """Rows for the octagons, the half-planes ``halfs`` and the discs ``discs`` (fixed pattern)."""
        env, params, N = self.env, self.params, self.params.horizon
        s2 = 1.0 / math.sqrt(2.0)
        rows_r, cols_r, vals_r, lo_r, hi_r = [], [], [], [], []
        # octagon diagonals of a_k and v_{k+1}: (x + y)/sqrt2 and (x - y)/sqrt2 within OCT * limit
        for base, lim in ((self._ia, params.a_max), (self._iv, params.v_max)):
            for sgn in (1.0, -1.0):
                cols_r.append(np.stack([base, base + 1], axis=1))
                vals_r.append(np.tile([s2, sgn * s2], (N, 1)))
                lo_r.append(np.full(N, -OCT * lim))
                hi_r.append(np.full(N, OCT * lim))
        # between knots the plan moves at most v_max h / 2 from the nearest one
        pad_self = params.v_max * self.h / 2.0
        for j in halfs:
            cols_r.append(np.stack([self._ir, self._ir + 1], axis=1))
            vals_r.append(np.tile(env.con_a[j], (N, 1)))
            lo_r.append(np.full(N, -np.inf))
            hi_r.append(np.full(N, float(env.con_b[j]) - params.margin - pad_self))
        for _ in discs:  # values and lower bounds written per solve
            cols_r.append(np.stack([self._ir, self._ir + 1], axis=1))
            vals_r.append(np.ones((N, 2)))
            lo_r.append(np.zeros(N))
            hi_r.append(np.full(N, np.inf))
        cols = np.concatenate(cols_r)  # (m, 2): every row has two entries
        m = cols.shape[0]
        rows = np.repeat(np.arange(m), 2)
        self._gvals = np.concatenate(vals_r).reshape(-1)
        # CSC positions of the entries: build with distinct placeholder values, then read them back
        tagged = sp.csc_matrix((np.arange(1, 2 * m + 1, dtype=float), (rows, cols.reshape(-1))), shape=(m, self.nv))
        self._perm = tagged.data.astype(np.int64) - 1
        self._G = sp.csc_matrix((self._gvals[self._perm], tagged.indices.copy(), tagged.indptr.copy()),
                                shape=(m, self.nv))
        self._hl = np.concatenate(lo_r)
        self._hu = np.concatenate(hi_r)
        self._disc0 = m - N * len(discs)
        self._key = (discs, halfs)
        self.solver = piqp.SparseSolver()
        self._settings()
        self._fresh = True

    def near(self, r0: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """Discs and half-planes that can bind within the horizon.

        Over ``N h`` the plan moves at most ``v_max N h`` and disc k at most ``speed_k N h``, so a
        disc whose clearance at the start exceeds ``margin + delta_k + (v_max + speed_k) N h``
        cannot come within ``margin + delta_k`` of any knot: its rows cannot bind and dropping
        them leaves the feasible set unchanged (likewise a half-plane farther than
        ``margin + v_max h / 2 + v_max N h``).  The rest after ``t_end`` is the haven's business.
        """
        env, p = self.env, self.params
        span = p.v_max * p.horizon * self.h
        halfs = np.flatnonzero(env.con_b - env.con_a @ r0 <= p.margin + p.v_max * self.h / 2.0 + span + 1e-9)
        if env.n_obstacles == 0:
            return np.zeros(0, dtype=np.int64), halfs
        centre = env.positions_at(np.array([env.index_of(t0)]))[0]
        clear = np.sqrt(((centre - r0[None, :]) ** 2).sum(axis=1)) - env.radii
        reach = p.margin + self._delta + (p.v_max + env.speed) * (p.horizon * self.h)
        return np.flatnonzero(clear <= reach), halfs

    def update(self, r0: np.ndarray, v0: np.ndarray, t0: float, goals: np.ndarray, prev: np.ndarray,
               cell_lo: np.ndarray, cell_hi: np.ndarray) -> int:
        """Write one problem's data (a new pattern when the near set changed); returns the disc rows.

        Parameters
        ----------
        r0, v0 : ndarray (2,)
            Start state at ``t0``.
        t0 : float
            Start time (a control tick).
        goals : ndarray (N, 2)
            Goal ``g_k`` of the knots 1..N.
        prev : ndarray (N, 2)
            The previous plan's positions at the knot times (the tangent points).
        cell_lo, cell_hi : ndarray (2,)
            The terminal haven cell (already shrunk).
        """
        env, p, h, N = self.env, self.params, self.h, self.params.horizon
        near, halfs = self.near(r0, t0)
        key = (tuple(near.tolist()), tuple(halfs.tolist()))
        if key != self._key:
            self._pattern(*key)
        self._c = np.zeros(self.nv)
        self._c[self._ir] = -2.0 * goals[:, 0]
        self._c[self._ir + 1] = -2.0 * goals[:, 1]
        # the first stage's rows hold r0 and v0 on their right-hand side
        self._b[0], self._b[1] = r0[0] + h * v0[0], r0[1] + h * v0[1]
        self._b[2], self._b[3] = v0[0], v0[1]
        if near.size:
            i0 = env.index_of(t0)
            idx = i0 + p.step_ticks * env.sub_per_tick * np.arange(1, N + 1)
            cen = env.positions_at(idx)[:, near, :]  # (N, nn, 2)
            diff = prev[:, None, :] - cen
            dist = np.sqrt((diff * diff).sum(axis=2))
            normal = diff / np.maximum(dist, 1e-12)[:, :, None]
            lower = (normal * cen).sum(axis=2) + env.radii[near][None, :] + p.margin + self._delta[near][None, :]
            e0 = 2 * self._disc0
            self._gvals[e0:] = normal.transpose(1, 0, 2).reshape(-1)
            self._hl[self._disc0:] = lower.T.reshape(-1)
            self._G.data[:] = self._gvals[self._perm]
        self._xl[self._ir[-1]:self._ir[-1] + 2] = cell_lo
        self._xu[self._ir[-1]:self._ir[-1] + 2] = cell_hi
        return int(near.size)

    def solve(self, r0: np.ndarray, v0: np.ndarray, t0: float, goals: np.ndarray, prev: np.ndarray,
              cell_lo: np.ndarray, cell_hi: np.ndarray) -> PlanSolution:
        """Update and solve; every PIQP status but SOLVED (with a finite solution) is a failure."""
        r0 = np.asarray(r0, dtype=float)
        v0 = np.asarray(v0, dtype=float)
        rows = self.update(r0, v0, t0, goals, prev, cell_lo, cell_hi)
        if self._fresh:
            self.solver.setup(self._P, self._c, self._A, self._b, self._G, self._hl, self._hu, self._xl, self._xu)
            self._fresh = False
            self.setups += 1
        else:
            self.solver.update(c=self._c, b=self._b, G=self._G, h_l=self._hl, h_u=self._hu, x_l=self._xl,
                               x_u=self._xu)
        status = self.solver.solve()
        name = PIQP_STATUS.get(status, "unknown")
        it = int(self.solver.result.info.iter)
        x = np.array(self.solver.result.x)
        if status != piqp.PIQP_SOLVED or not np.all(np.isfinite(x)):
            return PlanSolution(None, name, it, rows)
        acc = x.reshape(N := self.params.horizon, 6)[:, :2].copy()
        # the last interval brings the plan exactly to rest: recompute it from the integrated
        # velocity (the solver meets v_N = 0 only to its tolerance)
        v_prev = v0 + self.h * acc[:-1].sum(axis=0)
        acc[-1] = -v_prev / self.h
        return PlanSolution(Plan(float(t0), self.h, r0.copy(), v0.copy(), acc), name, it, rows)

    def problem(self) -> dict:
        """The last problem's data (for cross-checks against another solver)."""
        return dict(P=self._P, c=self._c.copy(), A=self._A, b=self._b.copy(), G=self._G.copy(),
                    h_l=self._hl.copy(), h_u=self._hu.copy(), x_l=self._xl.copy(), x_u=self._xu.copy())


def verify(plan: Plan, env: Environment, havens: HavenMap, params: PlanParams) -> tuple[bool, float, str]:
    """Fine check of a continuous plan (module docstring).

    Returns
    -------
    ok, min_clearance, reason : bool, float, str
        ``min_clearance`` is the smallest padded clearance minus the margin over the samples
        (>= 0 when ok); ``reason`` is "" when ok, else the first failed check.
    """
    r, v = plan.knots()
    vnorm = np.linalg.norm(v, axis=1)
    anorm = np.linalg.norm(plan.acc, axis=1)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(v)) and np.all(np.isfinite(plan.acc))):
        return False, -math.inf, "non_finite"
    if vnorm.max() > params.v_max * (1.0 + BOUND_TOL):
        return False, -math.inf, "speed"
    if anorm.max() > params.a_max * (1.0 + BOUND_TOL):
        return False, -math.inf, "accel"
    if vnorm[-1] > REST_TOL:
        return False, -math.inf, "not_at_rest"
    i0 = env.index_of(plan.t0)
    per = int(round(plan.h / env.dt_table))
    idx = i0 + np.arange(per * plan.n + 1)
    ts = idx * env.dt_table
    pos, _ = plan.sample_many(ts)
    dt = env.dt_table
    # speed bound per sample: the larger of the two knots around it (|v| is convex in t on an interval)
    kk = np.minimum(np.arange(idx.size) // per, plan.n - 1)
    vmax_s = np.maximum(vnorm[kk], vnorm[kk + 1])
    worst = math.inf
    if env.n_obstacles:
        # a disc whose clearance at t0 exceeds margin + (|v|_max + speed) (t_end - t0) + pad cannot
        # come within the margin of the plan: it is skipped (the rest after t_end is the haven's)
        c0 = env.positions_at(idx[:1])[0]
        span = plan.t_end - plan.t0
        v_top = float(vnorm.max())
        far = np.sqrt(((c0 - r[0][None, :]) ** 2).sum(axis=1)) - env.radii \
            > params.margin + (v_top + env.speed) * (span + dt)
        near = np.flatnonzero(~far)
        if near.size:
            cen = env.positions_at(idx)[:, near, :]  # (n, nn, 2)
            diff = pos[:, None, :] - cen
            dist = np.sqrt((diff * diff).sum(axis=2))
            pad = (vmax_s[:, None] + env.speed[near][None, :]) * dt / 2.0
            disc = dist - env.radii[near][None, :] - pad - params.margin
            worst = min(worst, float(disc.min()))
    if env.con_a.shape[0]:
        half = env.con_b[None, :] - pos @ env.con_a.T - (vmax_s * dt / 2.0)[:, None] - params.margin
        worst = min(worst, float(half.min()))
    if worst < 0.0:
        return False, worst, "clearance"
    if not havens.is_haven(r[-1], plan.t_end):
        return False, worst, "terminal_not_haven"
    return True, worst, ""
