"""``ob-cbf``: the observer (53) per barrier row plus a robust margin (the default filter).

Margin: the paper's N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55) with ``[safety] margins =
"fixed"`` (or with the paper's barrier); by default the derived one (docs/safety.md,
"Derived margins"):

* a deadbeat observer (k1 = 1/T unless set): Delta_hat is the last period's Delta at
  the torque then applied, up to N = T L + T J / 2 (one period's change of Delta at
  fixed torque and the ZOH residual), evaluated at the scenario's reference motion
  (:func:`agent.margins.row_margins`, the same numbers ``corral check`` prints);
* the torque dependence of Delta kept exact per model theta_v of a 3^p grid over the box:
  Delta(tau) = Delta(tau_prev) + c E_v (tau - tau_prev), E_v = M(theta_v)^{-1} - Mbar^{-1},
  one row per barrier and grid model (the true model is one point of the box);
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

from .barriers import BarrierTerms, Geometry
from .qp import SafetyQP
from .filter_base import BarrierParams, BarrierRows, FilterOutput, QPFilter, QPParams
from .margins import ModelBounds, RowMargins, end_of_period_bound
from .deadlock import DeadlockEscape
from .pairs import PairStates, neighbour_discs
from .squeeze import stadium_points
from .uncertainty import DisturbanceObserver, input_sensitivity, parameter_grid

if TYPE_CHECKING:
    from .controller import FollowerSpec, ObstacleState

__all__ = ["DerivedMargins", "PairParams", "ObCbfParams", "ObCbfFilter", "vertex_rows", "GRID_POINTS"]

#: models per parameter axis of the box for the torque-dependence rows: the box's vertices alone do
#: not cover its interior (M^{-1} is not affine in theta; tests/test_filters.py found 0.07 of violation
#: with 2), 3 per axis did not show any in the same test
GRID_POINTS = 3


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
    #: follower-follower rows ([safety] agent_radius > 0), None = off
    pairs: PairParams | None = None
    #: deadlock detection and detour (agent.deadlock)
    deadlock: bool = False


@dataclass(frozen=True)
class PairParams:
    """Pairwise rows against the follower in-neighbours' delayed samples (agent.pairs)."""

    distance: float  # 2 r: the smallest centre distance of two followers
    speed_max: float  # |dq| bound of every follower (the neighbours' motion between samples)
    neighbours: tuple[int, ...]  # the follower in-neighbours, in the controller's order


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


def vertex_rows(c: np.ndarray, g: np.ndarray, minv_nom: np.ndarray, minv_v: np.ndarray, rhs: np.ndarray,
                tau_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(g + c E_v) tau <= rhs + c E_v tau_prev`` for every vertex v, E_v = M_v^{-1} - Mbar^{-1}.

    With Delta_hat the (deadbeat) observer's estimate of Delta at ``tau_prev``, the model
    error at a new torque under vertex v's model is Delta_hat + c E_v (tau - tau_prev).
    Shapes: c, g (nb, d), minv_v (V, d, d), rhs (nb,) -> (V nb, d), (V nb,).
    """
    cE = np.einsum("kd,vde->vke", c, minv_v - minv_nom[None])  # (V, nb, d)
    return (g[None] + cE).reshape(-1, c.shape[1]), (rhs[None, :] + cE @ tau_prev).reshape(-1)


class ObCbfFilter(QPFilter):
    """The observer (53) estimates Delta per row; rows carry N(t) or the derived margins."""

    name = "ob-cbf"

    def __init__(self, spec: FollowerSpec, params: ObCbfParams) -> None:
        derived = params.derived is not None and params.barrier.kind == "ecbf"
        self.vertices = parameter_grid(spec.theta_bounds, GRID_POINTS) if derived else np.zeros((0, 0))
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
            rm = self.derived.rows
            self.N, self.J = rm.N, rm.J
            self.a1, self.a0 = params.barrier.alpha1, params.barrier.alpha0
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
        self.escape = None
        if self.derived is not None and self.derived.deadlock and spec.model.dof == 2 and spec.geometry.n_obstacles:
            self.escape = DeadlockEscape(spec.dt, self.derived.rows.speed, spec.geometry.n_obstacles)
        self.pairs = None if self.derived is None else self.derived.pairs
        if self.pairs is not None and self.pairs.neighbours:
            self._setup_pairs(spec, params)
        else:
            self.pairs = None

    def _setup_pairs(self, spec: FollowerSpec, params: ObCbfParams) -> None:
        """Rows for the neighbours as discs of radius 2 r: geometry [obstacles, pairs, half-planes]."""
        assert self.pairs is not None
        g = spec.geometry
        no, npair = g.n_obstacles, len(self.pairs.neighbours)
        ext = Geometry(radii=np.concatenate([g.radii, np.full(npair, self.pairs.distance)]), con_a=g.con_a, con_b=g.con_b)
        self.rows = BarrierRows(ext, params.barrier, spec.model.dof)
        self.nb_ext = ext.n_barriers
        self.qp = SafetyQP(spec.model.dof, ext.n_barriers * len(self.vertices), spec.gains.tau_max, params.qp.slack_penalty)
        # a neighbour row is an obstacle row of the largest obstacle margins (its speed bound is in the
        # prediction's inflation): N and J of the worst obstacle row, or of the worst row without obstacles
        src = slice(0, no) if no else slice(0, self.nb)
        self.N = np.concatenate([self.N[:no], np.full(npair, float(self.N[src].max())), self.N[no:]])
        self.J = np.concatenate([self.J[:no], np.full(npair, float(self.J[src].max())), self.J[no:]])
        self.keep = np.r_[0:no, no + npair:no + npair + g.con_b.size]  # the rows whose s_k are reported
        self.observer = DisturbanceObserver(ext.n_barriers, params.k1, params.eps0, params.l_delta)
        self.no_real = no

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray, pairs: PairStates | None = None) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        if self.pairs is not None:
            return self._apply_rows(t, q, dq, tau_bar, *self._with_pairs(q, dq, ob, pairs), tau_prev)
        p_eff = None
        if self.sweep is not None:
            # moving obstacles about to close a gap: rows on the closing strip (agent.squeeze); the
            # reported s_k stay the discs' own
            p_eff, v_eff, active = stadium_points(q, dq, ob.p, ob.v, self.radii_all, self.sweep, self.moving, self.walls,
                                                  self.derived.squeeze_needed, self.derived.obstacle_speed)
            if not active.any():
                p_eff = None
        if p_eff is not None:
            minv, _, s, bt = self.nominal(q, dq, type(ob)(p_eff, v_eff, ob.a))
            e = q[None, :] - ob.p
            s = s.copy()
            s[: self.radii_all.size] = np.einsum("ij,ij->i", e, e) - self.radii_all ** 2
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
        return self._solve_derived(q, dq, tau_bar, tau_prev, minv, bt, delta_hat, s, ob.p)

    def _solve_derived(self, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, tau_prev: np.ndarray, minv: np.ndarray,
                       bt: BarrierTerms, delta_hat: np.ndarray, s: np.ndarray, ob_p: np.ndarray) -> FilterOutput:
        """The derived rows: min(u, u_T) - N, one per barrier and box vertex; fast path without vertices."""
        assert self.qp is not None
        brake = -self.K * dq
        tau_nom = tau_bar
        if self.escape is not None and self.escape.active:
            tau_bar = tau_bar + self.escape.bias(q, ob_p, minv, tau_bar)
        u_T = end_of_period_bound(bt.sd, bt.s, self.a1, self.a0, self.dt, self.J)
        bound = np.minimum(bt.u, u_T) - self.N
        self.last_margin = bt.u - bound
        rhs = bound - bt.f - delta_hat
        # fast path: |c E_v (tau - tau_prev)| <= W |tau - tau_prev|_inf for every vertex, so a clipped
        # nominal torque that keeps the nominal rows with that much to spare keeps every vertex row
        tau_c = np.minimum(np.maximum(tau_bar, self.lo), self.hi)
        spare = self.W * float(np.abs(tau_c - tau_prev).max())
        excess = bt.g @ tau_c - rhs
        if float(excess.max()) + spare <= 0.0:
            self.observer.update(bt.f, bt.g, tau_c, delta_hat, self.dt)
            if self.escape is not None:
                self.escape.observe(q, dq, ob_p, minv, tau_nom, tau_c, -1)
            return FilterOutput(tau_c, "nominal", 0, s)
        minv_v, _ = self.model.minv_h_many(q, dq, self.vertices)
        G_v, h_v = vertex_rows(bt.c, bt.g, minv, minv_v, rhs, tau_prev)
        res = self.qp.solve(tau_bar, G_v, h_v, brake, lo=self.lo, hi=self.hi)
        self.observer.update(bt.f, bt.g, res.tau, delta_hat, self.dt)
        if self.escape is not None:
            no = self.escape.no
            k = int(np.argmax(excess[:no]))
            self.escape.observe(q, dq, ob_p, minv, tau_nom, res.tau, k if excess[k] > 0.0 else -1)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)

    def _with_pairs(self, q: np.ndarray, dq: np.ndarray, ob: ObstacleState, pairs: PairStates | None
                    ) -> tuple[ObstacleState, np.ndarray]:
        """The obstacle state with every follower neighbour appended as a predicted disc."""
        assert self.pairs is not None
        p, v = ob.p, ob.v
        if self.sweep is not None:
            p, v, _ = stadium_points(q, dq, ob.p, ob.v, self.radii_all, self.sweep, self.moving, self.walls,
                                     self.derived.squeeze_needed, self.derived.obstacle_speed)  # type: ignore[union-attr]
        pp, pv = neighbour_discs(q, pairs, self.pairs.speed_max, len(self.pairs.neighbours), q.size)
        ext = type(ob)(np.concatenate([p, pp]), np.concatenate([v, pv]), np.concatenate([ob.a, np.zeros_like(pp)]))
        s_true = None
        if self.sweep is not None:
            e = q[None, :] - ob.p
            s_true = np.einsum("ij,ij->i", e, e) - self.radii_all ** 2
        return ext, s_true

    def _apply_rows(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ext: ObstacleState,
                    s_obs: np.ndarray | None, tau_prev: np.ndarray) -> FilterOutput:
        minv, _, s_ext, bt = self.nominal(q, dq, ext)
        s = s_ext[self.keep].copy()
        if s_obs is not None:
            s[: self.no_real] = s_obs
        delta_hat, _ = self.observer.estimate(bt.psi, t)
        return self._solve_derived(q, dq, tau_bar, tau_prev, minv, bt, delta_hat, s, ext.p[: self.no_real])

    def state(self) -> list[np.ndarray]:
        return [self.observer.eta]
