"""The QP safety filter (56), solved with PIQP's dense solver.

    tau = argmin |tau - tau_bar|^2   s.t.  G tau + W |tau - tau_ref| <= h,  -tau_max <= tau <= tau_max

``W`` (optional, nonnegative) is the input sensitivity of the model error: an
estimate of Delta made at the last applied torque ``tau_ref`` is off by at most
``W |tau - tau_ref|`` at a new torque (see ``agent.safety.uncertainty.input_sensitivity``).
The absolute value is written with auxiliary variables z >= |tau - tau_ref|,
which keeps the problem a QP.

The dense solvers are set up once and updated each step.  Every PIQP status
is mapped at this boundary; anything but SOLVED (with a finite solution that
satisfies the constraints) counts as a failure.  Fallback chain:

1. nominal torque already feasible -> it is the QP's minimiser; no solver call.
2. hard QP (PIQP).
3. if infeasible or failed: the prioritised slack QP below -- counted in ``infeasible``.
4. if that also fails: ``brake`` torque supplied by the caller, clipped to the
   box -- counted in ``fallbacks``.

A non-finite nominal torque or bound (``tau_bar``, ``lo``, ``hi``, and ``tau_ref`` with
input sensitivity) goes straight to step 4 (status ``non_finite``): there is no
minimiser to look for, and a NaN bound would let anything through the feasibility test.
Non-finite barrier rows drop out of the QP (below); a non-finite brake counts as zero.

Barrier rows are scaled to unit norm before solving (same feasible set, better
conditioning: the log barrier's rows span many orders of magnitude).

The slack QP: one slack per row, priorities, no energy injection
-----------------------------------------------------------------
A single slack shared by every row (the previous fallback) relaxes *all* rows by
the same amount: with rho >> 1 it returns the torque that minimises the largest
violation, so a row 40 units from its obstacle is violated as much as one at 0.05,
and any row that merely binds the nominal torque slips by the same amount for free.
Here each barrier row k gets its own slack,

    min |tau - tau_bar|^2 + rho sum_k w_k (eps_k^2 + eps_k)
    s.t. G_k tau + W_k |tau - tau_ref| - eps_k <= h_k,  eps_k >= 0,  box,
         b . tau >= min(dissipation |brake|, max_box b . tau),   b = brake / |brake|,

the soft-constraint form of Kerrigan & Maciejowski (CDC 2000): the linear term makes
the penalty exact, so a row that *can* be kept (rho w_k larger than its multiplier)
is kept exactly and only rows in genuine conflict are relaxed.  Weights: equal by
default; a caller that knows which rows are urgent (e.g. the clearance of each
row's barrier) passes ``priority=`` (smaller = more urgent) and gets

    w_k = max(10^(-(p_k - p_min) / priority_scale), min_weight),

which approximates the lexicographic least violation of prioritised constraints
(Vada, Slupphaug, Johansen 2001; hierarchical QP, Escande, Mansard, Wieber 2014)
within one QP.  (Ranking by the rows' own bounds would be wrong for R-CBF: at speed a
far barrier's bound is dominated by the worst-case Coriolis term.)

The last row is the passivity condition: with ``brake = -K dq`` it reads
``tau . dq <= 0`` (``dissipation = 0``, default) -- the slack torque may not feed
kinetic energy.  For an EL plant without gravity d/dt (dq^T M dq / 2) = dq^T tau
whatever M and C are, so this holds for every parameter vector, unlike the
barrier rows it replaces.  Why it is needed: when the rows cannot be certified
because the follower is fast (R-CBF's worst-case drift grows like |dq|^2), the
least-violation torque otherwise accelerates it further (docs/safety.md).  The
bound is capped at what the box allows, so the problem stays feasible.

Rows that no torque in the box can violate get no slack (they are kept and
cannot make the problem infeasible).  To keep the problem small and its solver
set up once, only the ``slack_rows`` first rows (by priority, else by violation
at the clipped nominal torque) get their own slack; the other violable rows share
one (weight ``min_weight`` with priorities, 1 without).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import piqp

__all__ = ["QPResult", "SafetyQP", "STATUS_NAMES"]

STATUS_NAMES = {
    piqp.PIQP_SOLVED: "solved",
    piqp.PIQP_MAX_ITER_REACHED: "max_iter",
    piqp.PIQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    piqp.PIQP_DUAL_INFEASIBLE: "dual_infeasible",
    piqp.PIQP_NUMERICS: "numerics",
    piqp.PIQP_UNSOLVED: "unsolved",
    piqp.PIQP_INVALID_SETTINGS: "invalid_settings",
}

_FEAS_TOL = 1e-6


def _run_ns(solver: piqp.DenseSolver) -> int:
    """The solver's own run time of its last update + solve (PIQP info.run_time, seconds)."""
    return int(round(float(solver.result.info.run_time) * 1e9))
_Z_REG = 1e-6  # tiny weight on z keeps the Hessian positive definite
_H_CAP = 1e3


@dataclass
class QPResult:
    tau: np.ndarray
    #: "nominal" (no call needed), "qp", "slack", or "brake"
    mode: str
    status: str
    #: the solver's own run time (PIQP info.run_time: update + solve; slack: both problems), 0 without a call
    solve_ns: int
    #: largest row relaxation of the slack QP (0 otherwise)
    slack: float = 0.0
    #: number of rows the slack QP relaxed (eps_k > 1e-6)
    relaxed: int = 0


class SafetyQP:
    """Minimum-deviation torque filter with PIQP.

    Parameters
    ----------
    dof : int
        Torque dimension d.
    n_rows : int
        Number of barrier rows.
    tau_max : float
        Box bound on every torque component.
    slack_penalty : float
        rho of the slack QP.
    sensitivity : bool
        Whether rows carry the input-sensitivity term ``W |tau - tau_ref|``.
    slack_rows : int
        Rows that get their own slack (first by ``priority``, else the rows the clipped
        nominal torque violates most); the other violable rows share one.
    priority_scale : float
        Priority difference per decade of slack weight (units of ``priority``).
    min_weight : float
        Smallest slack weight with priorities (the shared tail slack has it).
    passive : bool
        Add the passivity row (uses the direction of ``brake``) to the slack QP.
    dissipation : float
        Required ``b . tau`` in units of ``|brake|`` (0: no energy injection; 1: at
        least the brake's dissipation).
    """

    def __init__(self, dof: int, n_rows: int, tau_max: float, slack_penalty: float, sensitivity: bool = False, *,
                 slack_rows: int = 16, priority_scale: float = 1.0, min_weight: float = 1e-3,
                 passive: bool = True, dissipation: float = 0.0) -> None:
        self.dof = d = dof
        self.n_rows = nb = n_rows
        self.tau_max = float(tau_max)
        self.rho = float(slack_penalty)
        self.sensitivity = sensitivity
        self.priority_scale = max(float(priority_scale), 1e-12)
        self.min_weight = float(min_weight)
        self.passive = passive
        self.dissipation = float(dissipation)
        #: when a list, every solver call appends (tau_bar, G, h) here (benchmarks re-solve them)
        self.trace: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self._lb = -self.tau_max * np.ones(d)
        self._ub = self.tau_max * np.ones(d)
        nz = d if sensitivity else 0
        self.nx = d + nz
        nb1 = max(nb, 1)  # PIQP wants a row; without barriers one zero row (0 <= 1) stands in
        rows = nb1 + 2 * nz
        # hard problem: x = (tau, z)
        self._G = np.zeros((rows, self.nx), order="F")
        self._h = np.ones(rows)
        if nz:
            self._G[nb1:nb1 + d, :d] = np.eye(d)
            self._G[nb1:nb1 + d, d:] = -np.eye(d)
            self._G[nb1 + d:, :d] = -np.eye(d)
            self._G[nb1 + d:, d:] = -np.eye(d)
        P = np.diag(np.concatenate([2.0 * np.ones(d), 2.0 * _Z_REG * np.ones(nz)]))
        self._c = np.zeros(self.nx)
        xl = np.concatenate([self._lb, np.zeros(nz)])
        xu = np.concatenate([self._ub, 2.0 * self.tau_max * np.ones(nz)])
        self._xl, self._xu = xl.copy(), xu.copy()
        self.hard = piqp.DenseSolver()
        self._settings(self.hard)
        self.hard.setup(np.asfortranarray(P), self._c.copy(), None, None, self._G.copy(order="F"), None, self._h.copy(), xl, xu)
        # slack problem: x = (tau, z, eps_1..eps_S, eps_tail); the column of each row is
        # chosen per step, so G, P and c are rewritten on every update (dense: same cost)
        self.n_slack = ns = min(max(int(slack_rows), 1), max(nb, 1))
        self._tail = nb > ns  # a shared last slack is only needed when rows outnumber the slacks
        ne = ns + int(self._tail)
        self._ns_x = self.nx + ne
        self._Ps = np.zeros((self._ns_x, self._ns_x), order="F")
        self._Ps[: self.nx, : self.nx] = P
        self._Gs = np.zeros((rows + 1, self._ns_x), order="F")
        self._hs = np.zeros(rows + 1)
        self._cs = np.zeros(self._ns_x)
        self._xls = np.concatenate([xl, np.zeros(ne)])
        self._xus = np.concatenate([xu, np.full(ne, np.inf)])
        diag = np.arange(self.nx, self._ns_x)
        self._Ps[diag, diag] = 2.0 * self.rho
        self._cs[self.nx:] = self.rho
        self.soft = piqp.DenseSolver()
        self._settings(self.soft)
        self.soft.setup(self._Ps.copy(order="F"), self._cs.copy(), None, None, self._Gs.copy(order="F"), None,
                        self._hs.copy(), self._xls.copy(), self._xus.copy())

    @staticmethod
    def _settings(solver: piqp.DenseSolver) -> None:
        solver.settings.verbose = False
        # PIQP then reports its own update + solve time (info.run_time), which is what qp_ns is
        solver.settings.compute_timings = True
        solver.settings.max_iter = 200
        solver.settings.eps_abs = 1e-9
        solver.settings.eps_rel = 1e-9

    def _lhs(self, tau: np.ndarray, G: np.ndarray, W: np.ndarray | None, tau_ref: np.ndarray | None) -> np.ndarray:
        out = G @ tau
        if W is not None and tau_ref is not None:
            out = out + W @ np.abs(tau - tau_ref)
        return out

    def _feasible(self, tau: np.ndarray, G: np.ndarray, h: np.ndarray, W: np.ndarray | None, tau_ref: np.ndarray | None,
                  lo: np.ndarray, hi: np.ndarray) -> bool:
        # the box test on the d entries in Python floats, the rows with array methods (np.all / np.any
        # cost several times more on these small arrays)
        for x, lo_j, hi_j in zip(tau.tolist(), lo.tolist(), hi.tolist()):
            if not math.isfinite(x) or x < lo_j - _FEAS_TOL or x > hi_j + _FEAS_TOL:
                return False
        return bool((self._lhs(tau, G, W, tau_ref) <= h + _FEAS_TOL).all())

    def weights(self, urgency: np.ndarray) -> np.ndarray:
        """Slack weights w_k in [min_weight, 1] from priorities (smaller = more urgent)."""
        u = np.where(np.isfinite(urgency), urgency, np.inf)
        if not np.isfinite(u).any():
            return np.full(u.shape, self.min_weight)
        with np.errstate(over="ignore", invalid="ignore"):
            rel = np.nan_to_num((u - u.min()) / self.priority_scale, nan=np.inf)
        return np.maximum(10.0 ** -np.minimum(rel, 300.0), self.min_weight)

    def solve(
        self,
        tau_bar: np.ndarray,
        G: np.ndarray,
        h: np.ndarray,
        brake: np.ndarray,
        W: np.ndarray | None = None,
        tau_ref: np.ndarray | None = None,
        lo: np.ndarray | None = None,
        hi: np.ndarray | None = None,
        priority: np.ndarray | None = None,
    ) -> QPResult:
        """Filter ``tau_bar`` through ``G tau + W |tau - tau_ref| <= h`` and the bounds.

        ``lo, hi`` (default the torque box) are this step's bounds, e.g. the box
        intersected with a slew-rate window around the last torque.  ``priority``
        (optional, one per row, smaller = more urgent, e.g. the clearance of the
        row's barrier) weights the rows of the slack QP; without it they weigh the same.
        """
        d, nb = self.dof, self.n_rows
        lo = self._lb if lo is None else lo
        hi = self._ub if hi is None else hi
        use_w = self.sensitivity and W is not None and tau_ref is not None
        if not use_w:
            W = tau_ref = None
        # one cheap test on the hot path: a sum of squares is finite unless an entry is not (or it
        # overflows, |x| > 1e154: then the exact test decides)
        sq = float(tau_bar @ tau_bar + lo @ lo + hi @ hi) + (0.0 if tau_ref is None else float(tau_ref @ tau_ref))
        if not math.isfinite(sq) and not all(np.isfinite(v).all() for v in (tau_bar, lo, hi, tau_ref) if v is not None):
            return self._brake(brake, lo, hi, "non_finite", 0)
        tau_c = np.minimum(np.maximum(tau_bar, lo), hi)
        if nb == 0:
            return QPResult(tau_c, "nominal", "solved", 0)
        # the isotropic cost makes the clipped nominal torque the QP's minimiser whenever it
        # satisfies the barrier rows (exact, no solver call): "nominal" = no barrier row binds
        if float((self._lhs(tau_c, G, W, tau_ref) - h).max()) <= 0.0:
            return QPResult(tau_c, "nominal", "solved", 0)
        rowmat = G if W is None else np.hstack([G, W])
        norms = np.sqrt(np.einsum("ij,ij->i", rowmat, rowmat))
        live = np.isfinite(norms) & np.isfinite(h) & (norms > 1e-300)
        # unit rows with |tau| <= tau_max: a bound beyond this can never bind (and PIQP treats huge
        # bounds as infinite, with a warning), so cap it
        cap = _H_CAP * (1.0 + self.tau_max)
        if live.all():  # the common case: the same values as the masked expressions below, fewer calls
            scale = 1.0 / norms
            Gn = rowmat * scale[:, None]
            hn = np.minimum(h * scale, cap)
        else:
            # a row that tau cannot influence (g = 0) or that is not finite drops out of the QP
            scale = np.where(live, 1.0 / np.where(live, norms, 1.0), 0.0)
            Gn = np.where(live[:, None], rowmat, 0.0) * scale[:, None]
            hn = np.minimum(np.where(live, np.where(live, h, 0.0) * scale, 1.0), cap)
        self._c[:d] = -2.0 * tau_bar
        self._G[:nb, : Gn.shape[1]] = Gn
        self._h[:nb] = hn
        if use_w:
            assert tau_ref is not None
            self._h[nb:nb + d] = tau_ref
            self._h[nb + d:] = -tau_ref
        if self.trace is not None:
            self.trace.append((tau_bar.copy(), self._G.copy(), self._h.copy()))
        self._xl[:d] = lo
        self._xu[:d] = hi
        self.hard.update(c=self._c, G=self._G, h_u=self._h, x_l=self._xl, x_u=self._xu)
        status = self.hard.solve()
        x = np.array(self.hard.result.x)
        name = STATUS_NAMES.get(status, "unknown")
        Wn = None if W is None else Gn[:, d:]
        if status == piqp.PIQP_SOLVED and self._feasible(x[:d], Gn[:, :d], hn, Wn, tau_ref, lo, hi):
            # the feasibility test allows _FEAS_TOL beyond the box: the actuator limit is hard
            return QPResult(np.minimum(np.maximum(x[:d], lo), hi), "qp", name, _run_ns(self.hard))
        return self._soft(tau_bar, Gn, hn, Wn, tau_ref, lo, hi, brake, priority, name, _run_ns(self.hard))

    def _soft(self, tau_bar: np.ndarray, Gn: np.ndarray, hn: np.ndarray, Wn: np.ndarray | None, tau_ref: np.ndarray | None,
              lo: np.ndarray, hi: np.ndarray, brake: np.ndarray, priority: np.ndarray | None, name: str, hard_ns: int) -> QPResult:
        """The prioritised slack QP (module docstring), then the brake."""
        d, nx, ns = self.dof, self.nx, self.n_slack
        Gt = Gn[:, :d]
        # largest value of each row over the box: G tau is linear and W |tau - ref| convex in
        # each tau_j, so the maximum is at a vertex, per component
        reach = np.maximum(Gt * lo, Gt * hi)
        if Wn is not None and tau_ref is not None:
            reach = np.maximum(Gt * lo + Wn * np.abs(lo - tau_ref), Gt * hi + Wn * np.abs(hi - tau_ref))
        can_violate = reach.sum(axis=1) > hn
        prio = None if priority is None else np.asarray(priority, dtype=float)
        ranked = prio is not None and prio.shape == hn.shape
        if ranked:
            urg = np.nan_to_num(prio, nan=np.inf, posinf=np.inf, neginf=-1e300)
        else:
            # no priorities: equal weights; the rows the clipped nominal torque violates most get
            # their own slacks when there are more violable rows than slacks
            tau_c = np.minimum(np.maximum(tau_bar, lo), hi)
            urg = -np.nan_to_num(self._lhs(tau_c, Gt, Wn, tau_ref) - hn, nan=-np.inf)
        urg = np.where(can_violate, urg, np.inf)
        # violable rows first, then by urgency: a violable row of infinite (or NaN) priority ties
        # with the rows that cannot be violated and must not lose its slack to one of them
        order = np.lexsort((urg, ~can_violate))
        n_can = int(can_violate.sum())
        own = order[: min(ns, n_can)]
        w = (self.weights(urg[own]) if ranked else np.ones(own.size)) if own.size else np.zeros(0)
        Gs, Ps, cs = self._Gs, self._Ps, self._cs
        Gs[:-1, :nx] = self._G
        Gs[:, nx:] = 0.0
        hs = self._hs
        hs[:-1] = self._h
        # passivity row: brake . tau >= min(0, max over the box), i.e. tau . dq <= 0 for brake = -K dq
        bn = np.nan_to_num(np.asarray(brake, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
        big = max(float(np.abs(bn).max()), 1e-300)
        bn = bn / big  # pre-scaled: |bn|^2 cannot overflow
        nrm = float(np.sqrt(bn @ bn))
        Gs[-1, :] = 0.0
        hs[-1] = 1.0
        if self.passive and nrm * big > 1e-12:
            bn = bn / nrm
            Gs[-1, :d] = -bn
            # bn . tau >= min(dissipation * |brake|, best the box allows): always feasible
            best = float(np.maximum(bn * lo, bn * hi).sum())
            hs[-1] = -min(self.dissipation * min(nrm * big, 1e300), best)
        Gs[own, nx + np.arange(own.size)] = -1.0
        wcol = np.full(self._ns_x - nx, self.min_weight if ranked else 1.0)
        wcol[: own.size] = w
        if self._tail:
            tail = order[own.size:n_can]
            Gs[tail, -1] = -1.0
        diag = np.arange(nx, self._ns_x)
        Ps[diag, diag] = 2.0 * self.rho * wcol
        cs[:nx] = self._c
        cs[nx:] = self.rho * wcol
        self._xls[:d] = lo
        self._xus[:d] = hi
        self.soft.update(P=Ps, c=cs, G=Gs, h_u=hs, x_l=self._xls, x_u=self._xus)
        status2 = self.soft.solve()
        xs = np.array(self.soft.result.x)
        elapsed = hard_ns + _run_ns(self.soft)
        if (status2 == piqp.PIQP_SOLVED and np.all(np.isfinite(xs))
                and np.all(xs[:d] >= lo - _FEAS_TOL) and np.all(xs[:d] <= hi + _FEAS_TOL)):
            tau = np.minimum(np.maximum(xs[:d], lo), hi)
            viol = np.maximum(self._lhs(tau, Gt, Wn, tau_ref) - hn, 0.0)
            return QPResult(tau, "slack", name, elapsed, float(viol.max()), int((viol > 1e-6).sum()))
        return self._brake(brake, lo, hi, f"{name}/{STATUS_NAMES.get(status2, 'unknown')}", elapsed)

    def _brake(self, brake: np.ndarray, lo: np.ndarray, hi: np.ndarray, status: str, elapsed: int) -> QPResult:
        """The last resort: ``brake`` (NaN entries as 0) clipped to the bounds within the box.

        A non-finite bound entry reads as the box's edge, so the torque is finite and within
        the actuator box whatever ``lo`` and ``hi`` hold.
        """
        tm = self.tau_max
        lo_s = np.clip(np.where(np.isfinite(lo), lo, -tm), -tm, tm)
        hi_s = np.clip(np.where(np.isfinite(hi), hi, tm), -tm, tm)
        b = np.nan_to_num(np.asarray(brake, dtype=float), nan=0.0)
        return QPResult(np.minimum(np.maximum(b, lo_s), hi_s), "brake", status, elapsed)
