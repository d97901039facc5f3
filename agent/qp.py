"""The QP safety filter (56), solved with PIQP's dense solver.

    tau = argmin |tau - tau_bar|^2   s.t.  G tau <= h,  -tau_max <= tau <= tau_max

The dense solvers are set up once and updated each step.  Every PIQP status
is mapped at this boundary; anything but SOLVED (with a finite solution that
satisfies the constraints) counts as a failure.  Fallback chain:

1. nominal torque already feasible -> it is the QP's minimiser; no solver call.
2. hard QP (PIQP).
3. if infeasible or failed: slack QP  min |tau - tau_bar|^2 + rho eps^2 + rho eps,
   G tau - eps <= h, eps >= 0 (always feasible) -- counted in ``infeasible``.
4. if that also fails: ``brake`` torque supplied by the caller, clipped to the
   box -- counted in ``fallbacks``.

Rows are scaled to unit norm before solving (same feasible set, better
conditioning: the log barrier's rows span many orders of magnitude).
"""

from __future__ import annotations

import time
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


@dataclass
class QPResult:
    tau: np.ndarray
    #: "nominal" (no call needed), "qp", "slack", or "brake"
    mode: str
    status: str
    solve_ns: int
    slack: float = 0.0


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
    """

    def __init__(self, dof: int, n_rows: int, tau_max: float, slack_penalty: float) -> None:
        self.dof = dof
        self.n_rows = n_rows
        self.tau_max = float(tau_max)
        self.rho = float(slack_penalty)
        d = dof
        self._lb = -self.tau_max * np.ones(d)
        self._ub = self.tau_max * np.ones(d)
        self.hard = piqp.DenseSolver()
        self._settings(self.hard)
        P = np.asfortranarray(2.0 * np.eye(d))
        self.hard.setup(P, np.zeros(d), None, None, np.asfortranarray(np.zeros((max(n_rows, 1), d))),
                        None, np.ones(max(n_rows, 1)), self._lb, self._ub)
        self.soft = piqp.DenseSolver()
        self._settings(self.soft)
        Ps = np.zeros((d + 1, d + 1))
        Ps[:d, :d] = 2.0 * np.eye(d)
        Ps[d, d] = 2.0 * self.rho
        self._Gs = np.zeros((max(n_rows, 1), d + 1), order="F")
        self._Gs[:, d] = -1.0
        self._cs = np.zeros(d + 1)
        self._cs[d] = self.rho
        self.soft.setup(np.asfortranarray(Ps), self._cs.copy(), None, None, self._Gs.copy(order="F"),
                        None, np.ones(max(n_rows, 1)),
                        np.concatenate([self._lb, [0.0]]), np.concatenate([self._ub, [np.inf]]))

    @staticmethod
    def _settings(solver: piqp.DenseSolver) -> None:
        solver.settings.verbose = False
        solver.settings.max_iter = 200
        solver.settings.eps_abs = 1e-9
        solver.settings.eps_rel = 1e-9

    def _feasible(self, tau: np.ndarray, G: np.ndarray, h: np.ndarray) -> bool:
        if not np.all(np.isfinite(tau)):
            return False
        if np.any(np.abs(tau) > self.tau_max * (1 + 1e-9) + _FEAS_TOL):
            return False
        return bool(np.all(G @ tau <= h + _FEAS_TOL))

    def solve(self, tau_bar: np.ndarray, G: np.ndarray, h: np.ndarray, brake: np.ndarray) -> QPResult:
        """Filter ``tau_bar`` through the rows ``G tau <= h`` and the torque box."""
        if self.n_rows == 0:
            return QPResult(np.clip(tau_bar, self._lb, self._ub), "nominal", "solved", 0)
        # the nominal torque is the QP's minimiser whenever it is feasible (exact, no solver call)
        if float(np.abs(tau_bar).max()) <= self.tau_max and float((G @ tau_bar - h).max()) <= 0.0:
            return QPResult(tau_bar.copy(), "nominal", "solved", 0)
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        ok = np.isfinite(norms) & np.isfinite(h)
        # a row with g = 0 cannot be influenced by tau: it drops out of the QP
        live = ok & (norms > 1e-300)
        scale = np.where(live, 1.0 / np.where(live, norms, 1.0), 0.0)
        Gn = np.where(live[:, None], G * scale[:, None], 0.0)
        hn = np.where(live, h * scale, 1.0)
        t0 = time.perf_counter_ns()
        self.hard.update(c=-2.0 * tau_bar, G=np.asfortranarray(Gn), h_u=hn)
        status = self.hard.solve()
        tau = np.array(self.hard.result.x)
        name = STATUS_NAMES.get(status, "unknown")
        if status == piqp.PIQP_SOLVED and self._feasible(tau, Gn, hn):
            return QPResult(tau, "qp", name, time.perf_counter_ns() - t0)
        d = self.dof
        self._Gs[:, :d] = Gn
        self._cs[:d] = -2.0 * tau_bar
        self.soft.update(c=self._cs, G=self._Gs, h_u=hn)
        status2 = self.soft.solve()
        x = np.array(self.soft.result.x)
        dt = time.perf_counter_ns() - t0
        if status2 == piqp.PIQP_SOLVED and np.all(np.isfinite(x)) and np.all(np.abs(x[:d]) <= self.tau_max + _FEAS_TOL):
            return QPResult(np.clip(x[:d], self._lb, self._ub), "slack", name, dt, float(x[d]))
        return QPResult(np.clip(np.nan_to_num(brake), self._lb, self._ub), "brake",
                        f"{name}/{STATUS_NAMES.get(status2, 'unknown')}", dt)
