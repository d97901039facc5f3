"""``ob-cbf``: the observer (53) per barrier row plus a robust margin (the default filter).

Margin: the paper's N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55) with ``[safety] margins =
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.safety.backup import BackupParams, BackupSet
from agent.safety.deadlock import DeadlockEscape
from agent.safety.filter_base import BarrierParams, BarrierRows, FilterOutput, QPFilter, QPParams
from agent.safety.haven import HavenEscape, HavenParams
from agent.safety.margins import ModelBounds, RowMargins, end_of_period_bound
from agent.safety.membership import SetMembership
from agent.safety.obcbf_fast import certify_nominal, fast_path_applies
from agent.safety.pairs import PairStates, neighbour_discs
from agent.safety.pinch import PinchEscape
from agent.safety.squeeze import ESCAPE_SHARE, stadium_points
from agent.safety.uncertainty import DisturbanceObserver, input_sensitivity, parameter_grid
from plant.barriers import BarrierTerms, Geometry, ecbf_bound
from plant.qp import SafetyQP

if TYPE_CHECKING:
    from agent.spec import FollowerSpec, ObstacleState

__all__ = ["DerivedMargins", "PairParams", "ObCbfParams", "ObCbfFilter", "vertex_rows", "GRID_POINTS"]

#: models per parameter axis of the box for the torque-dependence rows: the box's vertices alone do
#: not cover its interior (M^{-1} is not affine in theta; tests/test_filters.py found 0.07 of violation
#: with 2), 3 per axis did not show any in the same test
GRID_POINTS = 3


@dataclass(frozen=True)
class DerivedMargins:
    """What the derived margins need beyond the state (agent/safety/margins.py)."""

    bounds: ModelBounds  # sups over the box for this follower's nominal model
    rows: RowMargins  # N and J per barrier row at the reference motion
    #: per obstacle, the horizon T_h of the squeeze prediction (agent.safety.squeeze); 0 = static
    sweep_s: np.ndarray | None = None
    #: (no, nc) the width the inflated sets need between obstacle and half-plane (two standoffs)
    squeeze_needed: np.ndarray | None = None
    #: (no,) speed bound of each obstacle over the run
    obstacle_speed: np.ndarray | None = None
    #: follower-follower rows ([safety] agent_radius > 0), None = off
    pairs: PairParams | None = None
    #: deadlock detection and detour (agent.safety.deadlock)
    deadlock: bool = False
    #: backup-set rows against closing pockets (agent.safety.backup), None = off
    backup: BackupParams | None = None
    #: (no, no) the width the inflated sets need between two obstacles (squeezes between obstacles)
    squeeze_needed_ob: np.ndarray | None = None
    #: per time step of ``squeeze_step_s``: can a strip be active then (agent.safety.squeeze.squeeze_times)
    squeeze_mask: np.ndarray | None = None
    squeeze_step_s: float = 0.1
    #: per barrier row (obstacles, then half-planes): where the derived rows hold a follower at rest
    #: (agent.safety.margins.standoff); with ``pinch`` the escape from closing gaps (agent.safety.pinch)
    standoffs: np.ndarray | None = None
    pinch: bool = False
    #: the haven search against pockets that close within seconds (agent.safety.haven), None = off
    haven: HavenParams | None = None
    #: margins at the follower's own speed: speeds (k,) ascending and N, J per speed (k, nb); the row
    #: of the first speed >= |dq| is used (agent.safety.margins.speed_table); None = the reference motion's
    speeds: np.ndarray | None = None
    N_table: np.ndarray | None = None
    J_table: np.ndarray | None = None
    #: shrink the box with every measured period (agent.safety.membership); the grid rows follow it
    set_membership: bool = False


@dataclass(frozen=True)
class PairParams:
    """Pairwise rows against the follower in-neighbours' delayed samples (agent.safety.pairs)."""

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
        self._rows_ob: ObstacleState | None = None
        #: the observer's eta before the last step (None: not started), for _catch_up
        self._eta_before: np.ndarray | None = None
        #: the time since the last step's state (one period unless ticks were skipped)
        self._elapsed_s = spec.dt
        if self.derived is not None and self.derived.set_membership:
            self.membership = SetMembership(spec.model, spec.theta_bounds, spec.dt)
        sweep = None if self.derived is None else self.derived.sweep_s
        self.sweep = sweep if sweep is not None and np.any(sweep > 0) else None
        if self.sweep is not None:
            self.moving = self.sweep > 0
            self.radii_moving = spec.geometry.radii[self.moving]
            self.radii_all = spec.geometry.radii
            g = spec.geometry
            norms = np.sqrt((g.con_a ** 2).sum(axis=1))
            self.walls = [(float(a[0] / n), float(a[1] / n), float(b / n)) for a, b, n in zip(g.con_a, g.con_b, norms)]
            self.needed_ob = self.derived.squeeze_needed_ob  # type: ignore[union-attr]
            if (not self.walls and (self.needed_ob is None or g.n_obstacles < 2)) or spec.model.dof != 2:
                self.sweep = None
            self.mask = self.derived.squeeze_mask  # type: ignore[union-attr]
            self.mask_step = self.derived.squeeze_step_s  # type: ignore[union-attr]
        self.escape = None
        if self.derived is not None and self.derived.deadlock and spec.model.dof == 2 and spec.geometry.n_obstacles:
            # the detour goes no faster than the margins cover (the speed table's top, or the reference speed)
            v_cap = float(self.derived.speeds[-1]) if self.derived.speeds is not None else self.derived.rows.speed
            self.escape = DeadlockEscape(spec.dt, self.derived.rows.speed, spec.geometry.n_obstacles, v_cap)
        self.pinch = self._make_pinch(spec)
        hp = None if self.derived is None else self.derived.haven
        self.haven = HavenEscape(hp) if hp is not None and spec.model.dof == 2 else None
        #: the controller's adaptive estimate theta_hat (set before each step while a haven may be held):
        #: the haven's torque compensates with it, not with the nominal model
        self.theta_est: np.ndarray = self.theta_nom
        self.pairs = None if self.derived is None else self.derived.pairs
        if self.pairs is not None and self.pairs.neighbours:
            self._setup_pairs(spec, params)
        else:
            self.pairs = None
        self.backup = None
        bp = None if self.derived is None else self.derived.backup
        if bp is not None and spec.model.dof == 2 and spec.geometry.n_obstacles and bool(np.any(bp.moving)):
            g = spec.geometry
            norms = np.sqrt((g.con_a ** 2).sum(axis=1))
            walls = [(float(a[0] / n), float(a[1] / n), float(b / n)) for a, b, n in zip(g.con_a, g.con_b, norms)]
            self.backup = BackupSet(bp, g.radii, walls)
        # extra rows (strips in the single-follower path, backup rows): one larger QP, set up once
        self.n_extra = (self.nb if self.sweep is not None and self.pairs is None else 0) + \
            (bp.max_rows if self.backup is not None and bp is not None else 0)
        self.track_err = self.n_extra > 0
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (dq, Mbar^{-1}, hbar) last step
        if self.n_extra:
            nb_main = self.nb_ext if self.pairs is not None else self.nb
            self.qp_x = SafetyQP(spec.model.dof, (nb_main + self.n_extra) * len(self.vertices), spec.gains.tau_max,
                                 params.qp.slack_penalty)
            self._pad_c = np.zeros((self.n_extra, spec.model.dof))
        # the scalar pass of the common step (agent.safety.obcbf_fast), with its constants as floats
        self.fast = fast_path_applies(self)
        if self.fast:
            self.lo_f, self.hi_f, self._kJ_f, self._N_f = self.lo.tolist(), self.hi.tolist(), \
                np.broadcast_to(self._kJ, (self.nb,)).tolist(), np.broadcast_to(self.N, (self.nb,)).tolist()

    def _make_pinch(self, spec: FollowerSpec) -> PinchEscape | None:
        """The pinch escape (agent.safety.pinch) when it is on and some obstacle moves, else None."""
        d = self.derived
        if d is None or not d.pinch or d.standoffs is None or d.sweep_s is None or spec.model.dof != 2 \
                or not np.any(d.sweep_s > 0):
            return None
        g = spec.geometry
        norms = np.sqrt((g.con_a ** 2).sum(axis=1))
        walls = [(float(a[0] / n), float(a[1] / n), float(b / n)) for a, b, n in zip(g.con_a, g.con_b, norms)]
        # no faster than the margins cover, like the deadlock detour
        v_cap = float(d.speeds[-1]) if d.speeds is not None else d.rows.speed
        a_max = ESCAPE_SHARE * d.bounds.minv_min * spec.gains.tau_max
        return PinchEscape(g.radii, d.sweep_s > 0, walls, d.standoffs, d.sweep_s, v_cap, a_max)

    def _nominal_accel(self, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray) -> np.ndarray:
        """The acceleration the nominal model gives tau_bar (the haven's preferred direction)."""
        minv, h = self.model.minv_h(q, dq, self.theta_nom)
        return minv @ (tau_bar - h)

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
        self._fold_end_of_period()
        if self.N_tab is not None and self.J_tab is not None:
            def widen(tab: np.ndarray) -> np.ndarray:  # (not named ext: that is the geometry above)
                return np.concatenate([tab[:, :no], np.repeat(tab[:, src].max(axis=1, keepdims=True), npair, axis=1),
                                       tab[:, no:]], axis=1)
            self.N_tab, self.J_tab = widen(self.N_tab), widen(self.J_tab)
        self.keep = np.r_[0:no, no + npair:no + npair + g.con_b.size]  # the rows whose s_k are reported
        self.observer = DisturbanceObserver(ext.n_barriers, params.k1, params.eps0, params.l_delta)
        self.no_real = no

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray, pairs: PairStates | None = None) -> FilterOutput:
        k = int(round(t / self.dt)) if math.isfinite(t) else None
        last = self._last_step
        gap = k - last[0] if k is not None and last is not None else 1
        self._elapsed_s = self.dt
        if gap > 1 and last is not None and k is not None and np.isfinite(q).all() and np.isfinite(dq).all():
            # a real-time follower that skipped ticks: the last step's period was not one T
            tau_prev = self._catch_up(gap, q, dq, ob, pairs, tau_prev)
        elif self.plant_tau is not None and k is not None:
            tau_prev = self._held_by_plant(k, self.plant_tau, tau_prev)
        self._rows_ob = ob
        eta0 = self.observer.eta.copy() if self.observer.started else None
        out = self._apply(t, q, dq, tau_bar, ob, tau_prev, pairs)
        if k is not None:
            self._last_step = (k, out.tau, q.copy(), dq.copy(), self._rows_ob)
            self._eta_before = eta0
        return out

    def _catch_up(self, gap: int, q: np.ndarray, dq: np.ndarray, ob: ObstacleState, pairs: PairStates | None,
                  tau_prev: np.ndarray) -> np.ndarray:
        """The observer's estimate after ``gap`` > 1 periods since the last step (ticks skipped in real time).

        The observer (53) integrated the last step's period as one T; the plant ran ``h = gap T``. Its
        continuous form ``Delta_hat' = k1 (Delta - Delta_hat)`` over h, with the measured mean model error
        ``Delta_m = (psi - psi_0) / h - (f_0 + g_0 tau_held)``, is ``Delta_hat = Delta_hat_0 + min(1, k1 h)
        (Delta_m - Delta_hat_0)``, which for h = T is the forward-Euler step the observer takes (so a step
        after no gap is unchanged).  Without it the finite difference of psi over h divided by T read
        (gap - 1) periods of motion as model error (a real-time soak on a starved host: theta_hat and the
        rows bang against their bounds, the swarm leaves its hull).  The torque the plant held is the
        world's last one (``TickMsg.tau_held``), else the one sent; the rows are linearised at it, and
        the next acceleration error is measured over h (``_accel_error``)."""
        last = self._last_step
        assert last is not None
        _, sent, q0, dq0, ob0 = last
        held = self.plant_tau if self.plant_tau is not None and self.plant_tau.shape == sent.shape \
            and np.isfinite(self.plant_tau).all() else sent
        self._elapsed_s = h = gap * self.dt
        obs = self.observer
        if not obs.started or self._eta_before is None:
            return held
        bt0 = self.nominal(q0, dq0, ob0)[3]
        ob_now = self._with_pairs(q, dq, ob, pairs)[0] if self.pairs is not None else ob
        bt = self.nominal(q, dq, ob_now)[3]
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
               tau_prev: np.ndarray, pairs: PairStates | None = None) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        held, self.plant_tau = (tau_prev if self.plant_tau is None else self.plant_tau), None
        # (a non-finite time closes no period: the next call is then not the tick after it either)
        if self.membership is not None and math.isfinite(t) and self.membership.update(q, dq, held, int(round(t / self.dt))):
            # the box shrank: the grid models span the parameters still consistent with the plant
            # (here, once per step, so that the fast path below and every row path see the same box)
            self.vertices = parameter_grid(self.membership.box, GRID_POINTS)
        if self.haven is not None and (acc := self.haven.accel(q, dq, ob.p, ob.v, ob.a,
                                                                lambda: self._nominal_accel(q, dq, tau_bar))) is not None:
            # a pocket closing within seconds: go to the planned haven and wait (the rows filter it)
            tau_bar = self.model.M(q, self.theta_est) @ acc + self.model.minv_h(q, dq, self.theta_est)[1]
        if self.pinch is not None and (acc := self.pinch.accel(q, dq, ob.p, ob.v)) is not None:
            # a closing pinch: leave along the gap (the nominal gets the tangential part; the rows filter it)
            tau_bar = tau_bar + self.model.M(q, self.theta_nom) @ acc
        if self.pairs is not None:
            return self._apply_rows(t, q, dq, tau_bar, *self._with_pairs(q, dq, ob, pairs), tau_prev)
        strips = None
        if self.sweep is not None and self._may_squeeze(t):
            # moving obstacles about to close a gap: extra rows on the closing strips (agent.safety.squeeze),
            # next to the discs' own rows
            p_eff, v_eff, active = stadium_points(q, dq, ob.p, ob.v, self.radii_all, self.sweep, self.moving, self.walls,
                                                  self.derived.squeeze_needed, self.derived.obstacle_speed,
                                                  self.needed_ob)
            if active.any():
                strips = (type(ob)(p_eff, v_eff, ob.a), active)
        if self.fast and strips is None and (out := certify_nominal(self, q, dq, tau_bar, ob.p, ob.v, ob.a, tau_prev)):
            return out
        minv, hbar, s, bt = self.nominal(q, dq, ob)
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
        return self._solve_derived(q, dq, tau_bar, tau_prev, minv, hbar, bt, delta_hat, s, ob, strips)

    def _margins_at_speed(self, dq: np.ndarray, bt: BarrierTerms, ob: ObstacleState) -> tuple[np.ndarray, np.ndarray]:
        """N and J per row from the speed table (agent.safety.margins.speed_table), at each row's own speed.

        The curvature terms of an obstacle row come from the normal turning, at the *tangential*
        relative speed w_t: |h'''| <= 3 rho_t (|w| rho_t + A + a_ob) + j_ob with rho_t = w_t / dist
        (the table has rho = rel / r and |w| = rel, rel = v + v_ob + T A): the row's entry is the
        first speed v with rel >= sqrt((|w| + T A)(w_t + T A)).  A follower moving straight away
        from an obstacle does not raise that obstacle's margins (which would push it further).
        """
        assert self.speeds is not None and self.N_tab is not None and self.J_tab is not None
        no = self.radii_all.size if self.sweep is not None else self.spec.geometry.n_obstacles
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

    def _may_squeeze(self, t: float) -> bool:
        """False when the scenario's paths rule out every strip at t (agent.safety.squeeze.squeeze_times)."""
        m = self.mask
        if m is None:
            return True
        k = int(t / self.mask_step)
        return k + 1 >= m.size or bool(m[k]) or bool(m[k + 1])

    def _accel_error(self, dq: np.ndarray, tau_prev: np.ndarray) -> np.ndarray:
        """The measured acceleration error over the last period at the torque then held (deadbeat):
        ``(dq - dq_prev) / T - Mbar^{-1} (tau_prev - hbar)`` at the last step's state (0 at the first)."""
        prev = self._prev
        if prev is None:
            return np.zeros_like(dq)
        dq0, minv0, h0 = prev
        return (dq - dq0) / self._elapsed_s - minv0 @ (tau_prev - h0)

    def _backup_rows(self, q: np.ndarray, dq: np.ndarray, minv: np.ndarray, hbar: np.ndarray, err: np.ndarray,
                     h: np.ndarray, ob: ObstacleState) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(c, g, rhs) of this step's backup rows (agent.safety.backup), None when none applies."""
        assert self.backup is not None
        if not self.backup.gate(h, float(np.sqrt(dq @ dq))):
            return None
        rows = self.backup.rows(q, dq, ob.p, ob.v, ob.a)
        if rows is None:
            return None
        c, u = rows
        # the rows in the torque: c . (Mbar^{-1} (tau - hbar) + err) <= u - |c| N
        norms = np.sqrt(np.einsum("ij,ij->i", c, c))
        rhs = u + c @ (minv @ hbar) - c @ err - norms * self.backup.p.accel_margin
        return c, c @ minv, rhs

    def _solve_derived(self, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, tau_prev: np.ndarray, minv: np.ndarray,
                       hbar: np.ndarray, bt: BarrierTerms, delta_hat: np.ndarray, s: np.ndarray, ob: ObstacleState,
                       strips: tuple[ObstacleState, np.ndarray] | None = None) -> FilterOutput:
        """The derived rows: min(u, u_T) - N, one per barrier and box vertex; fast path without vertices.

        ``strips`` (the strip obstacles and which are active) and the backup rows are extra rows
        next to the barriers' own rows (the discs stay: a follower inside a strip when it
        appears is still kept off the disc); their model error is the measured acceleration
        error on their normal (the observer tracks the own rows only).
        """
        assert self.qp is not None
        brake = -self.K * dq
        tau_nom = tau_bar
        ob_p = ob.p
        if self.escape is not None and self.escape.active and (self.pinch is None or self.pinch.pair is None) \
                and (self.haven is None or not self.haven.active):
            tau_bar = tau_bar + self.escape.bias(q, dq, ob_p, minv, tau_bar)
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
        extra: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        if self.track_err and (strips is not None or self.backup is not None):
            err = self._accel_error(dq, tau_prev)
            if strips is not None:
                sob, active = strips
                idx = np.nonzero(active)[0]
                _, bs = self.rows.terms(q, dq, sob, minv, hbar)
                a1s, a0s = self.a1, self.a0
                hs, hds = bs.s[idx], bs.sd[idx]
                uTs = end_of_period_bound(hds, hs, a1s, a0s, self.dt, J[idx])
                cs = bs.c[idx]
                extra.append((cs, bs.g[idx], np.minimum(ecbf_bound(hds, hs, a1s, a0s), uTs) - N[idx] - bs.f[idx] - cs @ err))
            if self.backup is not None:
                back = self._backup_rows(q, dq, minv, hbar, err, bt.s, ob)
                if back is not None:
                    extra.append(back)
        if self.track_err:
            self._prev = (dq, minv, hbar)  # for the next step's acceleration error
        ok = float(excess.max()) + spare <= 0.0
        for c_x, g_x, r_x in extra:
            if ok:
                ok = float((g_x @ tau_c - r_x + spare * np.sqrt(np.einsum("ij,ij->i", c_x, c_x))).max()) <= 0.0
        if ok:
            self.observer.update(bt.f, bt.g, tau_c, delta_hat, self.dt)
            if self.escape is not None:
                self.escape.observe(q, dq, ob_p, minv, tau_nom, tau_c, -1)
            return FilterOutput(tau_c, "nominal", 0, s)
        minv_v, _ = self.model.minv_h_many(q, dq, self.vertices)
        if not extra:
            G_v, h_v = vertex_rows(bt.c, bt.g, minv, minv_v, rhs, tau_prev)
            res = self.qp.solve(tau_bar, G_v, h_v, brake, lo=self.lo, hi=self.hi)
        else:
            m = self.n_extra - sum(x[0].shape[0] for x in extra)
            pad = self._pad_c[:m]
            C = np.concatenate([bt.c] + [x[0] for x in extra] + [pad])
            G = np.concatenate([bt.g] + [x[1] for x in extra] + [pad])
            R = np.concatenate([rhs] + [x[2] for x in extra] + [np.ones(m)])
            G_v, h_v = vertex_rows(C, G, minv, minv_v, R, tau_prev)
            res = self.qp_x.solve(tau_bar, G_v, h_v, brake, lo=self.lo, hi=self.hi)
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
                                     self.derived.squeeze_needed, self.derived.obstacle_speed,  # type: ignore[union-attr]
                                     self.needed_ob)
        pp, pv = neighbour_discs(q, pairs, self.pairs.speed_max, len(self.pairs.neighbours), q.size)
        ext = type(ob)(np.concatenate([p, pp]), np.concatenate([v, pv]), np.concatenate([ob.a, np.zeros_like(pp)]))
        s_true = None
        if self.sweep is not None:
            e = q[None, :] - ob.p
            s_true = np.einsum("ij,ij->i", e, e) - self.radii_all ** 2
        return ext, s_true

    def _apply_rows(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ext: ObstacleState,
                    s_obs: np.ndarray | None, tau_prev: np.ndarray) -> FilterOutput:
        minv, hbar, s_ext, bt = self.nominal(q, dq, ext)
        self._rows_ob = ext  # the observer's rows include the neighbours' discs
        s = s_ext[self.keep].copy()
        if s_obs is not None:
            s[: self.no_real] = s_obs
        delta_hat, _ = self.observer.estimate(bt.psi, t)
        real = type(ext)(ext.p[: self.no_real], ext.v[: self.no_real], ext.a[: self.no_real])
        return self._solve_derived(q, dq, tau_bar, tau_prev, minv, hbar, bt, delta_hat, s, real)

    def state(self) -> list[np.ndarray]:
        return [self.observer.eta]
