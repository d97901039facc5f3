"""The QP safety filter (56), solved with PIQP's dense solver.

    tau = argmin |tau - tau_bar|^2   s.t.  G tau + W |tau - tau_ref| <= h,  -tau_max <= tau <= tau_max

``W`` (optional, nonnegative) is the input sensitivity of the model error: an
estimate of Delta made at the last applied torque ``tau_ref`` is off by at most
``W |tau - tau_ref|`` at a new torque (see ``agent.uncertainty.input_sensitivity``).
The absolute value is written with auxiliary variables z >= |tau - tau_ref|,
which keeps the problem a QP.

The dense solvers are set up once and updated each step.  Every PIQP status
is mapped at this boundary; anything but SOLVED (with a finite solution that
satisfies the constraints) counts as a failure.  Fallback chain:

1. nominal torque already feasible -> it is the QP's minimiser; no solver call.
2. hard QP (PIQP).
3. if infeasible or failed: slack QP  min |tau - tau_bar|^2 + rho eps^2 + rho eps
   with eps >= 0 subtracted from every barrier row (always feasible) --
   counted in ``infeasible``.
4. if that also fails: ``brake`` torque supplied by the caller, clipped to the
   box -- counted in ``fallbacks``.

Barrier rows are scaled to unit norm before solving (same feasible set, better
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
_Z_REG = 1e-6  # tiny weight on z keeps the Hessian positive definite
_H_CAP = 1e3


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
    sensitivity : bool
        Whether rows carry the input-sensitivity term ``W |tau - tau_ref|``.
    """

    def __init__(self, dof: int, n_rows: int, tau_max: float, slack_penalty: float, sensitivity: bool = False) -> None:
        self.dof = d = dof
        self.n_rows = nb = n_rows
        self.tau_max = float(tau_max)
        self.rho = float(slack_penalty)
        self.sensitivity = sensitivity
        #: when a list, every solver call appends (tau_bar, G, h) here (benchmarks re-solve them)
        self.trace: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self._lb = -self.tau_max * np.ones(d)
        self._ub = self.tau_max * np.ones(d)
        nz = d if sensitivity else 0
        self.nx = d + nz
        rows = max(nb, 1) + 2 * nz
        # hard problem: x = (tau, z)
        self._G = np.zeros((rows, self.nx), order="F")
        self._h = np.ones(rows)
        if nz:
            self._G[nb:nb + d, :d] = np.eye(d)
            self._G[nb:nb + d, d:] = -np.eye(d)
            self._G[nb + d:, :d] = -np.eye(d)
            self._G[nb + d:, d:] = -np.eye(d)
        P = np.diag(np.concatenate([2.0 * np.ones(d), 2.0 * _Z_REG * np.ones(nz)]))
        self._c = np.zeros(self.nx)
        xl = np.concatenate([self._lb, np.zeros(nz)])
        xu = np.concatenate([self._ub, 2.0 * self.tau_max * np.ones(nz)])
        self._xl, self._xu = xl.copy(), xu.copy()
        self._xls, self._xus = np.concatenate([xl, [0.0]]), np.concatenate([xu, [np.inf]])
        self.hard = piqp.DenseSolver()
        self._settings(self.hard)
        self.hard.setup(np.asfortranarray(P), self._c.copy(), None, None, self._G.copy(order="F"), None, self._h.copy(), xl, xu)
        # slack problem: x = (tau, z, eps)
        Ps = np.zeros((self.nx + 1, self.nx + 1))
        Ps[: self.nx, : self.nx] = P
        Ps[-1, -1] = 2.0 * self.rho
        self._Gs = np.zeros((rows, self.nx + 1), order="F")
        self._Gs[:, : self.nx] = self._G
        self._Gs[:nb, -1] = -1.0
        self._cs = np.zeros(self.nx + 1)
        self._cs[-1] = self.rho
        self.soft = piqp.DenseSolver()
        self._settings(self.soft)
        self.soft.setup(np.asfortranarray(Ps), self._cs.copy(), None, None, self._Gs.copy(order="F"), None, self._h.copy(),
                        np.concatenate([xl, [0.0]]), np.concatenate([xu, [np.inf]]))

    @staticmethod
    def _settings(solver: piqp.DenseSolver) -> None:
        solver.settings.verbose = False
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
        if not np.all(np.isfinite(tau)) or np.any(tau < lo - _FEAS_TOL) or np.any(tau > hi + _FEAS_TOL):
            return False
        return bool(np.all(self._lhs(tau, G, W, tau_ref) <= h + _FEAS_TOL))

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
    ) -> QPResult:
        """Filter ``tau_bar`` through ``G tau + W |tau - tau_ref| <= h`` and the bounds.

        ``lo, hi`` (default the torque box) are this step's bounds, e.g. the box
        intersected with a slew-rate window around the last torque.
        """
        d, nb = self.dof, self.n_rows
        lo = self._lb if lo is None else lo
        hi = self._ub if hi is None else hi
        tau_c = np.minimum(np.maximum(tau_bar, lo), hi)
        if nb == 0:
            return QPResult(tau_c, "nominal", "solved", 0)
        use_w = self.sensitivity and W is not None and tau_ref is not None
        if not use_w:
            W = tau_ref = None
        # the isotropic cost makes the clipped nominal torque the QP's minimiser whenever it
        # satisfies the barrier rows (exact, no solver call): "nominal" = no barrier row binds
        if float((self._lhs(tau_c, G, W, tau_ref) - h).max()) <= 0.0:
            return QPResult(tau_c, "nominal", "solved", 0)
        rowmat = G if W is None else np.hstack([G, W])
        norms = np.sqrt(np.einsum("ij,ij->i", rowmat, rowmat))
        live = np.isfinite(norms) & np.isfinite(h) & (norms > 1e-300)
        # a row that tau cannot influence (g = 0) or that is not finite drops out of the QP
        scale = np.where(live, 1.0 / np.where(live, norms, 1.0), 0.0)
        Gn = np.where(live[:, None], rowmat, 0.0) * scale[:, None]
        # unit rows with |tau| <= tau_max: a bound beyond this can never bind (and PIQP treats huge
        # bounds as infinite, with a warning), so cap it
        hn = np.minimum(np.where(live, np.where(live, h, 0.0) * scale, 1.0), _H_CAP * (1.0 + self.tau_max))
        self._c[:d] = -2.0 * tau_bar
        self._G[:nb, : Gn.shape[1]] = Gn
        self._h[:nb] = hn
        if use_w:
            assert tau_ref is not None
            self._h[nb:nb + d] = tau_ref
            self._h[nb + d:] = -tau_ref
        if self.trace is not None:
            self.trace.append((tau_bar.copy(), self._G.copy(), self._h.copy()))
        t0 = time.perf_counter_ns()
        self._xl[:d] = lo
        self._xu[:d] = hi
        self.hard.update(c=self._c, G=self._G, h_u=self._h, x_l=self._xl, x_u=self._xu)
        status = self.hard.solve()
        x = np.array(self.hard.result.x)
        name = STATUS_NAMES.get(status, "unknown")
        Wn = None if W is None else Gn[:, d:]
        if status == piqp.PIQP_SOLVED and self._feasible(x[:d], Gn[:, :d], hn, Wn, tau_ref, lo, hi):
            return QPResult(x[:d], "qp", name, time.perf_counter_ns() - t0)
        self._Gs[:, : self.nx] = self._G
        self._cs[: self.nx] = self._c
        self._xls[:d] = lo
        self._xus[:d] = hi
        self.soft.update(c=self._cs, G=self._Gs, h_u=self._h, x_l=self._xls, x_u=self._xus)
        status2 = self.soft.solve()
        xs = np.array(self.soft.result.x)
        elapsed = time.perf_counter_ns() - t0
        if status2 == piqp.PIQP_SOLVED and np.all(np.isfinite(xs)) and np.all(xs[:d] >= lo - _FEAS_TOL) and np.all(xs[:d] <= hi + _FEAS_TOL):
            return QPResult(np.minimum(np.maximum(xs[:d], lo), hi), "slack", name, elapsed, float(xs[-1]))
        return QPResult(np.minimum(np.maximum(np.nan_to_num(brake), lo), hi), "brake",
                        f"{name}/{STATUS_NAMES.get(status2, 'unknown')}", elapsed)
