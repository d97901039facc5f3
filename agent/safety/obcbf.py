"""``ob-cbf``: the paper's filter -- the observer (53) per barrier row plus a robust margin.

Margin: the paper's N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55) with ``[safety.obcbf] margins =
"fixed"`` (or with the paper's barrier); by default the derived one (docs/safety.md,
"Derived margins"):

* a deadbeat observer (k1 = 1/T unless set): Delta_hat is the last period's Delta at
  the torque then applied, up to N = T L + T J / 2 (one period's change of Delta at
  fixed torque and the ZOH residual), evaluated at the scenario's reference motion
  (:func:`agent.safety.margins.row_margins`, the same numbers ``corral check`` prints);
* the torque dependence of Delta kept exact per model theta_v of a 3^p grid over the box:
  Delta(tau) = Delta(tau_prev) + c E_v (tau - tau_prev), E_v = M(theta_v)^{-1} - Mbar^{-1},
  one row per barrier and grid model (the true model is one point of the box);
* the ZOH condition at the *end* of the period under the held torque (Taylor with
  remainder, ``J >= |h'''|`` on the period)::

      -h'' (1 + a1 T + a0 T^2/2) <= (a1 + a0 T) h' + a0 h - J (T + a1 T^2/2 + a0 T^3/6)

  Its gradient in tau is the sample row's times a positive constant, so the two merge
  into one bound ``min(u, u_T)``: no extra QP rows.

The QP (56) is not always feasible (rows of two barriers can conflict, the torque box can
be too small for a row) and the paper leaves that case open: ``plant.qp.SafetyQP`` then
solves its slack QP (one slack per row, counted in ``qp.infeasible``) and, if that fails
too, returns the brake ``-K dq`` clipped to the box (``qp.fallbacks``).  Nothing else acts
on the torque (docs/safety.md, "The ob-cbf variant").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.safety.filter_base import BarrierParams, FilterOutput, QPFilter, QPParams
from agent.safety.margins import ModelBounds, RowMargins, end_of_period_bound
from agent.safety.membership import SetMembership
from agent.safety.obcbf_fast import certify_nominal, fast_path_applies
from agent.safety.uncertainty import DisturbanceObserver, input_sensitivity, parameter_grid
from plant.barriers import BarrierTerms

if TYPE_CHECKING:
    from agent.spec import FollowerSpec, ObstacleState

__all__ = ["DerivedMargins", "ObCbfParams", "ObCbfFilter", "vertex_rows", "GRID_POINTS"]

#: models per parameter axis of the box for the torque-dependence rows: the box's vertices alone do
#: not cover its interior (M^{-1} is not affine in theta; tests/test_filters.py found 0.07 of violation
#: with 2), 3 per axis did not show any in the same test
GRID_POINTS = 3


@dataclass(frozen=True)
class DerivedMargins:
    """What the derived margins need beyond the state (agent/safety/margins.py)."""

    bounds: ModelBounds  # sups over the box for this follower's nominal model
    rows: RowMargins  # N and J per barrier row at the reference motion
    #: (no,) speed bound of each obstacle over the run (the speed table's relative speed)
    obstacle_speed: np.ndarray | None = None
    #: margins at the follower's own speed: speeds (k,) ascending and N, J per speed (k, nb); the row
    #: of the first speed >= |dq| is used (agent.safety.margins.speed_table); None = the reference motion's
    speeds: np.ndarray | None = None
    N_table: np.ndarray | None = None
    J_table: np.ndarray | None = None
    #: shrink the box with every measured period (agent.safety.membership); the grid rows follow it
    set_membership: bool = False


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
    E = minv_v - minv_nom[None]
    if c.shape[1] == 2:
        # d = 2: c_k0 E_v[0, :] + c_k1 E_v[1, :] by broadcasting, + 0 as einsum sums from zero (a sum of
        # -0 is +0): the einsum's values (NaN payloads aside) at half its cost on these small stacks
        cE = (c[None, :, 0:1] * E[:, None, 0, :] + c[None, :, 1:2] * E[:, None, 1, :]) + 0.0
    else:
        cE = np.einsum("kd,vde->vke", c, E)  # (V, nb, d)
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
        self.N_tab: np.ndarray | None = None
        if self.derived is not None:
            rm = self.derived.rows
            self.N, self.J = rm.N, rm.J
            self.speeds = self.derived.speeds
            self.N_tab, self.J_tab = self.derived.N_table, self.derived.J_table
            self.ref_accel = rm.accel
            nc = spec.geometry.con_b.size
            ob_speed = self.derived.obstacle_speed
            self.ob_speed = np.concatenate([ob_speed if ob_speed is not None else np.zeros(spec.geometry.n_obstacles),
                                            np.zeros(nc)])
            self.a1, self.a0 = params.barrier.alpha1, params.barrier.alpha0
            self.W = self.derived.bounds.W
            self._fold_end_of_period()
        #: the parameters consistent with the measurements so far (agent.safety.membership), None = off
        self.membership = None
        #: the torque the plant held over the period that ends at the next step's state, when the world
        #: said (TickMsg.tau_held, FollowerController.plant_held); None: this filter's last output
        self.plant_tau: np.ndarray | None = None
        #: the last step: (tick, torque sent, q, dq, the obstacle state its observer rows were built on)
        self._last_step: tuple[int, np.ndarray, np.ndarray, np.ndarray, ObstacleState] | None = None
        #: the observer's eta before the last step (None: not started), for _catch_up
        self._eta_before: np.ndarray | None = None
        if self.derived is not None and self.derived.set_membership:
            self.membership = SetMembership(spec.model, spec.theta_bounds, spec.dt)
        # the scalar pass of the common step (agent.safety.obcbf_fast), with its constants as floats
        self.fast = fast_path_applies(self)
        if self.fast:
            self.lo_f, self.hi_f, self._kJ_f, self._N_f = self.lo.tolist(), self.hi.tolist(), \
                np.broadcast_to(self._kJ, (self.nb,)).tolist(), np.broadcast_to(self.N, (self.nb,)).tolist()

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        k = int(round(t / self.dt)) if math.isfinite(t) else None
        last = self._last_step
        gap = k - last[0] if k is not None and last is not None else 1
        if gap > 1 and last is not None and k is not None and np.isfinite(q).all() and np.isfinite(dq).all():
            # a real-time follower that skipped ticks: the last step's period was not one T
            tau_prev = self._catch_up(gap, q, dq, ob, tau_prev)
        elif self.plant_tau is not None and k is not None:
            tau_prev = self._held_by_plant(k, self.plant_tau, tau_prev)
        eta0 = self.observer.eta.copy() if self.observer.started else None
        out = self._apply(t, q, dq, tau_bar, ob, tau_prev)
        if k is not None:
            self._last_step = (k, out.tau, q.copy(), dq.copy(), ob)
            self._eta_before = eta0
        return out

    def _catch_up(self, gap: int, q: np.ndarray, dq: np.ndarray, ob: ObstacleState, tau_prev: np.ndarray) -> np.ndarray:
        """The observer's estimate after ``gap`` > 1 periods since the last step (ticks skipped in real time).

        The observer (53) integrated the last step's period as one T; the plant ran ``h = gap T``. Its
        continuous form ``Delta_hat' = k1 (Delta - Delta_hat)`` over h, with the measured mean model error
        ``Delta_m = (psi - psi_0) / h - (f_0 + g_0 tau_held)``, is ``Delta_hat = Delta_hat_0 + min(1, k1 h)
        (Delta_m - Delta_hat_0)``, which for h = T is the forward-Euler step the observer takes (so a step
        after no gap is unchanged).  Without it the finite difference of psi over h divided by T read
        (gap - 1) periods of motion as model error (a real-time soak on a starved host: theta_hat and the
        rows bang against their bounds, the swarm leaves its hull).  The torque the plant held is the
        world's last one (``TickMsg.tau_held``), else the one sent; the rows are linearised at it."""
        last = self._last_step
        assert last is not None
        _, sent, q0, dq0, ob0 = last
        held = self.plant_tau if self.plant_tau is not None and self.plant_tau.shape == sent.shape \
            and np.isfinite(self.plant_tau).all() else sent
        h = gap * self.dt
        obs = self.observer
        if not obs.started or self._eta_before is None:
            return held
        bt0 = self.nominal(q0, dq0, ob0)[3]
        bt = self.nominal(q, dq, ob)[3]
        if bt.psi.shape != bt0.psi.shape or bt.psi.shape != obs.eta.shape:
            return held
        k1 = obs.k1
        delta0 = k1 * bt0.psi - self._eta_before
        measured = (bt.psi - bt0.psi) / h - (bt0.f + bt0.g @ held)
        delta = delta0 + min(1.0, k1 * h) * (measured - delta0)
        if np.isfinite(delta).all():
            obs.eta = k1 * bt.psi - delta
        return held

    def _held_by_plant(self, k: int, held: np.ndarray, tau_prev: np.ndarray) -> np.ndarray:
        """The torque this step's model error is measured at: the one the plant held (the world said).

        The observer integrated the last period with the torque this filter sent; when the plant got
        another one (a command the world held, its brake), its estimate is off by ``g (held - sent)``,
        and so would be every row linearised at the sent torque.  Re-integrated here with the held
        torque (the last step's ``g``, recomputed at its state only when they differ), so that Delta_hat
        is the model error at the torque the plant got; the rows are then linearised at that torque.
        Only for the period right after this filter's last step (tick k - 1): else unchanged.
        """
        last = self._last_step
        if last is None or last[0] != k - 1 or not np.isfinite(held).all() or held.shape != tau_prev.shape:
            return tau_prev
        _, sent, q0, dq0, ob0 = last
        if np.array_equal(held, sent):
            return tau_prev
        if self.observer.started:
            bt = self.nominal(q0, dq0, ob0)[3]
            self.observer.eta = self.observer.eta + self.dt * self.observer.k1 * (bt.g @ (held - sent))
        return held

    def _apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
               tau_prev: np.ndarray) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        held, self.plant_tau = (tau_prev if self.plant_tau is None else self.plant_tau), None
        # (a non-finite time closes no period: the next call is then not the tick after it either)
        if self.membership is not None and math.isfinite(t) and self.membership.update(q, dq, held, int(round(t / self.dt))):
            # the box shrank: the grid models span the parameters still consistent with the plant
            # (here, once per step, so that the fast path below and every row path see the same box)
            self.vertices = parameter_grid(self.membership.box, GRID_POINTS)
        if self.fast and (out := certify_nominal(self, q, dq, tau_bar, ob.p, ob.v, ob.a, tau_prev)):
            return out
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
        return self._solve_derived(q, dq, tau_bar, tau_prev, minv, bt, delta_hat, s, ob)

    def _margins_at_speed(self, dq: np.ndarray, bt: BarrierTerms, ob: ObstacleState) -> tuple[np.ndarray, np.ndarray]:
        """N and J per row from the speed table (agent.safety.margins.speed_table), at each row's own speed.

        The curvature terms of an obstacle row come from the normal turning, at the *tangential*
        relative speed w_t: |h'''| <= 3 rho_t (|w| rho_t + A + a_ob) + j_ob with rho_t = w_t / dist
        (the table has rho = rel / r and |w| = rel, rel = v + v_ob + T A): the row's entry is the
        first speed v with rel >= sqrt((|w| + T A)(w_t + T A)).  A follower moving straight away
        from an obstacle does not raise that obstacle's margins (which would push it further).
        """
        assert self.speeds is not None and self.N_tab is not None and self.J_tab is not None
        no = self.spec.geometry.n_obstacles
        speed = math.sqrt(float(dq @ dq))
        look = np.full(self.N_tab.shape[1], speed)
        if no:
            w = dq[None, :] - ob.v[:no]
            ww = np.einsum("ij,ij->i", w, w)
            hd = bt.sd[:no]
            ta = self.dt * self.ref_accel
            wt = np.sqrt(np.maximum(ww - hd * hd, 0.0))
            look[:no] = np.sqrt((np.sqrt(ww) + ta) * (wt + ta)) - self.ob_speed[:no] - ta
        idx = np.minimum(np.searchsorted(self.speeds, look), self.speeds.size - 1)
        cols = np.arange(idx.size)
        return self.N_tab[idx, cols], self.J_tab[idx, cols]

    def _fold_end_of_period(self) -> None:
        """Constants of agent.safety.margins.end_of_period_bound for the fixed J: u_T = kd h' + kh h - kJ."""
        T, a1, a0 = self.dt, self.a1, self.a0
        c_h = 1.0 + a1 * T + 0.5 * a0 * T * T
        c_j = T + 0.5 * a1 * T * T + a0 * T ** 3 / 6.0
        self._kd, self._kh, self._kJ = (a1 + a0 * T) / c_h, a0 / c_h, self.J * (c_j / c_h)

    def _solve_derived(self, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, tau_prev: np.ndarray, minv: np.ndarray,
                       bt: BarrierTerms, delta_hat: np.ndarray, s: np.ndarray, ob: ObstacleState) -> FilterOutput:
        """The derived rows: min(u, u_T) - N, one per barrier and box vertex; fast path without vertices."""
        assert self.qp is not None
        brake = -self.K * dq
        N, J = self.N, self.J
        if self.N_tab is not None:
            N, J = self._margins_at_speed(dq, bt, ob)
        if J is self.J:
            u_T = self._kd * bt.sd + self._kh * bt.s - self._kJ  # end_of_period_bound with J fixed, folded
        else:
            u_T = end_of_period_bound(bt.sd, bt.s, self.a1, self.a0, self.dt, J)
        bound = np.minimum(bt.u, u_T) - N
        self.last_margin = bt.u - bound
        rhs = bound - bt.f - delta_hat
        # fast path: |c E_v (tau - tau_prev)| <= W |tau - tau_prev|_inf for every vertex, so a clipped
        # nominal torque that keeps the nominal rows with that much to spare keeps every vertex row
        tau_c = np.minimum(np.maximum(tau_bar, self.lo), self.hi)
        spare = self.W * float(np.abs(tau_c - tau_prev).max())
        excess = bt.g @ tau_c - rhs
        if float(excess.max()) + spare <= 0.0:
            self.observer.update(bt.f, bt.g, tau_c, delta_hat, self.dt)
            return FilterOutput(tau_c, "nominal", 0, s)
        minv_v, _ = self.model.minv_h_many(q, dq, self.vertices)
        G_v, h_v = vertex_rows(bt.c, bt.g, minv, minv_v, rhs, tau_prev)
        res = self.qp.solve(tau_bar, G_v, h_v, brake, lo=self.lo, hi=self.hi)
        self.observer.update(bt.f, bt.g, res.tau, delta_hat, self.dt)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)

    def state(self) -> list[np.ndarray]:
        return [self.observer.eta]
