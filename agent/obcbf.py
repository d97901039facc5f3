"""``ob-cbf``: the observer (53) per barrier row plus a robust margin (the default filter).

Margin: the paper's N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55) with ``[safety] margins =
"fixed"`` (or with the paper's barrier); by default the derived one (docs/safety.md,
"Derived margins"):

* a deadbeat observer (k1 = 1/T unless set): Delta_hat is the last period's Delta at
  the torque then applied, up to N = T L + T J / 2 (one period's change of Delta at
  fixed torque and the ZOH residual), evaluated at the scenario's reference motion
  (:func:`agent.margins.row_margins`, the same numbers ``corral check`` prints);
* the torque dependence of Delta kept exact per vertex theta_v of the parameter box:
  Delta(tau) = Delta(tau_prev) + c E_v (tau - tau_prev), E_v = M(theta_v)^{-1} - Mbar^{-1},
  one row per barrier and vertex (the true model is one point of the box);
* the ZOH condition at the *end* of the period under the held torque (Taylor with
  remainder, ``J >= |h'''|`` on the period)::

      -h'' (1 + a1 T + a0 T^2/2) <= (a1 + a0 T) h' + a0 h - J (T + a1 T^2/2 + a0 T^3/6)

  Its gradient in tau is the sample row's times a positive constant, so the two merge
  into one bound ``min(u, u_T)``: no extra QP rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .barriers import BarrierTerms
from .filter_base import BarrierParams, FilterOutput, QPFilter, QPParams
from .margins import ModelBounds, RowMargins
from .squeeze import stadium_points
from .uncertainty import DisturbanceObserver, input_sensitivity, parameter_grid

if TYPE_CHECKING:
    from .controller import FollowerSpec, ObstacleState

__all__ = ["DerivedMargins", "ObCbfParams", "ObCbfFilter"]


@dataclass(frozen=True)
class DerivedMargins:
    """What the derived margins need beyond the state (agent/margins.py)."""

    bounds: ModelBounds  # sups over the box for this follower's nominal model
    rows: RowMargins  # N and J per barrier row at the reference motion
    #: per obstacle, the horizon T_h of the squeeze prediction (agent.squeeze); 0 = static
    sweep_s: np.ndarray | None = None
    #: (no, nc) the width the inflated sets need between obstacle and half-plane (two standoffs)
    squeeze_needed: np.ndarray | None = None
    #: (no,) speed bound of each obstacle over the run
    obstacle_speed: np.ndarray | None = None


@dataclass(frozen=True)
class ObCbfParams:
    barrier: BarrierParams
    qp: QPParams
    k1: float
    l_delta: float
    eps0: float
    input_robust: bool = False
    #: None: the paper's fixed N(t); else the derived margins (per follower, agent.setup)
    derived: DerivedMargins | None = None
    name: str = "ob-cbf"


class ObCbfFilter(QPFilter):
    """The observer (53) estimates Delta per row; rows carry N(t) or the derived margins."""

    name = "ob-cbf"

    def __init__(self, spec: FollowerSpec, params: ObCbfParams) -> None:
        derived = params.derived is not None and params.barrier.kind == "ecbf"
        self.vertices = parameter_grid(spec.theta_bounds, 2) if derived else np.zeros((0, 0))
        rows = spec.geometry.n_barriers * (len(self.vertices) if derived else 1)
        super().__init__(spec, params.barrier, params.qp, rows, params.input_robust)
        self.nb = spec.geometry.n_barriers
        self.p = params
        self.observer = DisturbanceObserver(self.nb, params.k1, params.eps0, params.l_delta)
        self.grid = parameter_grid(spec.theta_bounds) if params.input_robust else None
        self.derived = params.derived if params.barrier.kind == "ecbf" else None
        #: the last step's margin per row (u - row bound: observer bound + sampling), diagnostics
        self.last_margin = np.zeros(self.nb)
        if self.derived is not None:
            T = spec.dt
            a1, a0 = params.barrier.alpha1, params.barrier.alpha0
            rm = self.derived.rows
            self.N = rm.N
            self.c_h = 1.0 + a1 * T + 0.5 * a0 * T * T
            self.jc = rm.J * (T + 0.5 * a1 * T * T + a0 * T ** 3 / 6.0)
            self.a1, self.a0 = a1, a0
            self.W = self.derived.bounds.W
        sweep = None if self.derived is None else self.derived.sweep_s
        self.sweep = sweep if sweep is not None and np.any(sweep > 0) else None
        if self.sweep is not None:
            self.moving = self.sweep > 0
            self.radii_moving = spec.geometry.radii[self.moving]
            self.radii_all = spec.geometry.radii
            g = spec.geometry
            norms = np.sqrt((g.con_a ** 2).sum(axis=1))
            self.walls = [(float(a[0] / n), float(a[1] / n), float(b / n)) for a, b, n in zip(g.con_a, g.con_b, norms)]
            if not self.walls or spec.model.dof != 2:
                self.sweep = None

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        if self.sweep is not None:
            # moving obstacles: rows on the capsule each sweeps over its horizon (agent.squeeze); the
            # reported s_k stay the discs' own
            p_eff, v_eff, _ = stadium_points(q, dq, ob.p, ob.v, self.radii_all, self.sweep, self.moving, self.walls,
                                           self.derived.squeeze_needed, self.derived.obstacle_speed)
            minv, _, s, bt = self.nominal(q, dq, type(ob)(p_eff, v_eff, ob.a))
            e = q[None, :] - ob.p[self.moving]
            s = s.copy()
            s[np.nonzero(self.moving)[0]] = np.einsum("ij,ij->i", e, e) - self.radii_moving ** 2
        else:
            minv, _, s, bt = self.nominal(q, dq, ob)
        delta_hat, n_t = self.observer.estimate(bt.psi, t)
        assert self.qp is not None
        brake = -self.K * dq
        if self.derived is None:
            h_rows = bt.u - bt.f - (delta_hat + n_t)
            if self.grid is not None:
                W = input_sensitivity(self.model, q, dq, bt.c, minv, self.grid)
                res = self.qp.solve(tau_bar, bt.g, h_rows, brake, W, tau_prev, self.lo, self.hi)
            else:
                res = self.qp.solve(tau_bar, bt.g, h_rows, brake, lo=self.lo, hi=self.hi)
            self.observer.update(bt.f, bt.g, res.tau, delta_hat, self.dt)
            return FilterOutput(res.tau, res.mode, res.solve_ns, s)
        u_T = ((self.a1 + self.a0 * self.dt) * bt.sd + self.a0 * bt.s - self.jc) / self.c_h
        bound = np.minimum(bt.u, u_T) - self.N
        self.last_margin = bt.u - bound
        rhs = bound - bt.f - delta_hat
        # fast path: |c E_v (tau - tau_prev)| <= W |tau - tau_prev|_inf for every vertex, so a clipped
        # nominal torque that keeps the nominal rows with that much to spare keeps every vertex row
        tau_c = np.minimum(np.maximum(tau_bar, self.lo), self.hi)
        spare = self.W * float(np.abs(tau_c - tau_prev).max())
        if float((bt.g @ tau_c - rhs).max()) + spare <= 0.0:
            self.observer.update(bt.f, bt.g, tau_c, delta_hat, self.dt)
            return FilterOutput(tau_c, "nominal", 0, s)
        # rows per vertex: (g + c E_v) tau <= rhs + c E_v tau_prev
        minv_v, _ = self.model.minv_h_many(q, dq, self.vertices)
        cE = np.einsum("kd,vde->vke", bt.c, minv_v - minv[None])  # (V, nb, d)
        G_v = (bt.g[None] + cE).reshape(-1, q.size)
        h_v = (rhs[None, :] + cE @ tau_prev).reshape(-1)
        res = self.qp.solve(tau_bar, G_v, h_v, brake, lo=self.lo, hi=self.hi)
        self.observer.update(bt.f, bt.g, res.tau, delta_hat, self.dt)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)

    def state(self) -> list[np.ndarray]:
        return [self.observer.eta]
