"""The follower's controller: observer (6), auxiliary variables (7)-(10),
adaptive law (11)-(12) and the safety filter (56), as one pure step function.

``FollowerController.step(k, meas, inbox, obstacles)`` takes the tick, the
follower's measured state, the neighbour messages delivered by tick k (already
delayed by the network) and the obstacle states, and returns the torque.  It
keeps its own history so that, for a neighbour message sent at tick s, it pairs
the neighbour's state with *its own* state at tick s, i.e. q_i(t - T_ij) as in
(6)-(8).  No sockets, no clocks: the in-process runner and the Zenoh agent node
call exactly this code.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .barriers import Geometry, PlanarECBF, barrier_terms, distance_terms, safety_terms
from .models import ELModel
from .qp import SafetyQP
from .uncertainty import DisturbanceObserver, GPResidual, input_sensitivity, parameter_grid, robust_rows

__all__ = ["Gains", "SafetyParams", "FollowerSpec", "NeighborState", "ObstacleState", "StepOutput", "FollowerController"]

HISTORY = 4096  # ticks of own history kept (40 s at 100 Hz): older neighbour samples are stale


@dataclass(frozen=True)
class Gains:
    sigma: float
    lam: float
    K: float
    Xi: float
    tau_max: float


@dataclass(frozen=True)
class SafetyParams:
    filter: str
    barrier: str
    xi: float
    delta: float
    iota: float
    k1: float
    alpha1: float
    alpha0: float
    l_delta: float
    eps0: float
    slack_penalty: float
    apf_gain: float
    apf_range: float
    gp_window: int
    gp_lengthscale: float
    gp_beta: float
    gp_noise: float
    input_robust: bool = True


@dataclass(frozen=True)
class FollowerSpec:
    """Everything a follower knows before the run starts (no true parameters)."""

    agent_id: int
    model: ELModel
    theta0: np.ndarray  # nominal parameters: initial estimate and the model of the CBFs
    theta_bounds: np.ndarray  # (p, 2) known box for the projection of (12) and R-CBF
    neighbors: tuple[int, ...]  # in-neighbour ids (followers and leaders)
    leader_ids: frozenset[int]
    gains: Gains
    safety: SafetyParams
    geometry: Geometry
    dt: float
    v0: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class NeighborState:
    """A state message: follower (q, dq, v_hat) or leader (q, dq, v=dq), sent at tick ``seq``."""

    sender: int
    seq: int
    q: np.ndarray
    dq: np.ndarray
    v: np.ndarray


@dataclass(frozen=True)
class ObstacleState:
    p: np.ndarray  # (no, d)
    v: np.ndarray
    a: np.ndarray


@dataclass
class StepOutput:
    tau: np.ndarray
    tau_bar: np.ndarray
    s: np.ndarray
    mode: str  # nominal | qp | slack | brake | apf | none
    qp_ns: int
    step_ns: int
    stale: int


class FollowerController:
    """One follower's control law; state is private, inputs arrive as arguments."""

    def __init__(self, spec: FollowerSpec) -> None:
        self.spec = spec
        d = spec.model.dof
        self.d = d
        self.v_hat = np.array(spec.v0, dtype=float)
        self.theta_hat = np.array(spec.theta0, dtype=float)
        self.theta_nom = np.array(spec.theta0, dtype=float)
        self.lo = spec.theta_bounds[:, 0].copy()
        self.hi = spec.theta_bounds[:, 1].copy()
        # own history, one row per tick: [q, dq, v_hat] (the pairing of (6)-(8))
        self.hist = np.zeros((HISTORY, 3 * d))
        # newest message per in-neighbour, rows [q, dq, v] in spec.neighbors order; seq -1 = none yet
        self._nbr_row = {nid: r for r, nid in enumerate(spec.neighbors)}
        self._nbr = np.zeros((len(spec.neighbors), 3 * d))
        self._nbr_seq = [-1] * len(spec.neighbors)
        nb = spec.geometry.n_barriers
        sp = spec.safety
        self.uses_qp = sp.filter in ("ob-cbf", "n-cbf", "r-cbf", "gp-cbf") and nb > 0
        self.input_robust = sp.filter == "ob-cbf" and sp.input_robust
        self.grid = parameter_grid(spec.theta_bounds) if sp.filter == "r-cbf" or self.input_robust else None
        rows = nb * len(self.grid) if sp.filter == "r-cbf" and self.grid is not None else nb
        self.qp = SafetyQP(d, rows, spec.gains.tau_max, sp.slack_penalty, self.input_robust) if self.uses_qp else None
        self.observer = DisturbanceObserver(nb, sp.k1, sp.eps0, sp.l_delta) if sp.filter == "ob-cbf" else None
        self.gp = (
            GPResidual(d, sp.gp_window, sp.gp_lengthscale, sp.gp_noise, sp.gp_beta) if sp.filter == "gp-cbf" else None
        )
        self.tau_prev = np.zeros(d)
        self.lo_tau = -spec.gains.tau_max * np.ones(d)
        self.hi_tau = spec.gains.tau_max * np.ones(d)
        self.nb = nb
        self.con_norms = np.sqrt((spec.geometry.con_a**2).sum(axis=1))
        self._sign = np.array([n in spec.leader_ids for n in spec.neighbors])
        # the fused d = 2 kernel of the ECBF rows: same numbers as the vectorised pair, 7x faster
        self.planar = PlanarECBF(spec.geometry) if d == 2 and sp.barrier == "ecbf" and nb else None

    # -- the control law ------------------------------------------------------------
    def _coupling(self, k: int) -> tuple[np.ndarray, int]:
        """Sums of (7), (10) and (6) over the neighbour samples held at tick k: [pos, vel, obs].

        Each neighbour sample sent at tick s is paired with the own state of tick s.
        A neighbour never heard from contributes nothing (no information, no term); one
        whose newest sample is older than the history is stale and dropped.
        """
        rows = [r for r, sq in enumerate(self._nbr_seq) if sq >= 0 and k - sq < HISTORY]
        known = sum(1 for sq in self._nbr_seq if sq >= 0)
        if not rows:
            return np.zeros(3 * self.d), known
        hist_rows = [self._nbr_seq[r] % HISTORY for r in rows]
        if len(rows) == len(self._nbr_seq):
            diff = np.add.reduce(self.hist[hist_rows] - self._nbr, axis=0)
        else:
            diff = np.add.reduce(self.hist[hist_rows] - self._nbr[rows], axis=0)
        return diff, known - len(rows)

    def hold_history(self, last: int, k: int) -> None:
        """Hold the own state of tick ``last`` over the skipped ticks (last, k).

        A node that misses ticks (a late measurement in real time) still receives
        neighbour samples stamped with those ticks; they are paired with the last
        own state it knew.
        """
        src = self.hist[last % HISTORY].copy()
        for s in range(last + 1, min(k, last + HISTORY)):
            self.hist[s % HISTORY] = src

    def step(self, k: int, q: np.ndarray, dq: np.ndarray, inbox: list[NeighborState], obstacles: ObstacleState) -> StepOutput:
        """Compute the torque for tick ``k`` from measured (q, dq) and delivered messages."""
        t0 = time.perf_counter_ns()
        spec, g = self.spec, self.spec.gains
        dt = spec.dt
        t = k * dt
        d = self.d
        row = self.hist[k % HISTORY]
        row[:d] = q
        row[d : 2 * d] = dq
        row[2 * d :] = self.v_hat
        for msg in inbox:
            r = self._nbr_row.get(msg.sender)
            if r is not None and msg.seq > self._nbr_seq[r]:
                self._nbr_seq[r] = msg.seq
                nrow = self._nbr[r]
                nrow[:d] = msg.q
                nrow[d : 2 * d] = msg.dq
                nrow[2 * d :] = msg.v
        sums, stale = self._coupling(k)
        pos, vel, obs = sums[:d], sums[d : 2 * d], sums[2 * d :]
        vdot = -g.lam * obs  # observer (6)
        zeta_d = self.v_hat - g.sigma * pos  # (7)
        zeta_dd = vdot - g.sigma * vel  # (10)
        theta_err = dq - zeta_d  # (8): vartheta
        model = spec.model
        Y = model.regressor(q, dq, zeta_dd, zeta_d)  # Y(q, dq, x = zeta'', y = zeta') of (9)
        tau_bar = -g.K * theta_err + Y @ self.theta_hat  # (11)
        tau, mode, qp_ns, s = self._filter(t, q, dq, tau_bar, obstacles)
        # adaptive law (12) with projection onto the known box (keeps V* non-increasing)
        self.theta_hat = np.minimum(np.maximum(self.theta_hat - dt * g.Xi * (Y.T @ theta_err), self.lo), self.hi)
        self.v_hat = self.v_hat + dt * vdot
        self.tau_prev = tau
        return StepOutput(tau, tau_bar, s, mode, qp_ns, time.perf_counter_ns() - t0, stale)

    # -- the safety filter ----------------------------------------------------------
    def _filter(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState) -> tuple[np.ndarray, str, int, np.ndarray]:
        spec, sp, g = self.spec, self.spec.safety, self.spec.gains
        geom = spec.geometry
        lo, hi = self.lo_tau, self.hi_tau  # the actuator box
        if sp.filter == "none" or self.nb == 0:
            s = safety_terms(q, dq, ob.p, ob.v, ob.a, geom)[0]
            return np.minimum(np.maximum(tau_bar, lo), hi), "none", 0, s
        if sp.filter == "apf":
            s = safety_terms(q, dq, ob.p, ob.v, ob.a, geom)[0]
            return np.minimum(np.maximum(tau_bar + self._apf(q, ob), lo), hi), "apf", 0, s
        minv, h = spec.model.minv_h(q, dq, self.theta_nom)
        if self.planar is not None:
            s, bt = self.planar.terms(q, dq, ob.p, ob.v, ob.a, minv, h, sp.alpha1, sp.alpha0)
        elif sp.barrier == "ecbf":
            # the ECBF works on the clearances h; the paper's s_k follow from them exactly:
            # s = h (h + 2r) for obstacles, s = h |a| for half-planes
            hval, sd, alpha, beta = distance_terms(q, dq, ob.p, ob.v, ob.a, geom)
            no = geom.n_obstacles
            s = np.concatenate([hval[:no] * (hval[:no] + 2.0 * geom.radii), hval[no:] * self.con_norms])
            bt = barrier_terms(sp.barrier, hval, sd, alpha, beta, minv, h, sp.xi, sp.delta, sp.iota, sp.alpha1, sp.alpha0)
        else:
            s, sd, alpha, beta = safety_terms(q, dq, ob.p, ob.v, ob.a, geom)
            bt = barrier_terms(sp.barrier, s, sd, alpha, beta, minv, h, sp.xi, sp.delta, sp.iota, sp.alpha1, sp.alpha0)
        if sp.filter == "ob-cbf":
            assert self.observer is not None
            delta_hat, n_t = self.observer.estimate(bt.psi, t)
            margin = delta_hat + n_t
        elif sp.filter == "n-cbf":
            margin = np.zeros(self.nb)
        elif sp.filter == "r-cbf":
            G_rob, h_rob = robust_rows(spec.model, q, dq, bt.c, bt.f, bt.u, minv, h, self.grid)
            assert self.qp is not None
            res = self.qp.solve(tau_bar, G_rob, h_rob, -g.K * dq, lo=lo, hi=hi)
            return res.tau, res.mode, res.solve_ns, s
        else:  # gp-cbf
            assert self.gp is not None
            self.gp.observe(q, dq, spec.dt, spec.model, self.theta_nom)
            mean, std, jac = self.gp.predict(np.concatenate([q, dq, self.tau_prev]), self.d)
            # Delta(tau) ~ c.(mean + J (tau - tau_prev)): the J part moves into the row's gradient
            bt.g = bt.g + bt.c @ jac
            margin = bt.c @ (mean - jac @ self.tau_prev) + sp.gp_beta * np.sqrt(np.einsum("ij,ij->i", bt.c, bt.c)) * std
        h_rows = bt.u - bt.f - margin
        brake = -g.K * dq
        assert self.qp is not None
        if self.input_robust:
            W = input_sensitivity(spec.model, q, dq, bt.c, minv, self.grid)
            res = self.qp.solve(tau_bar, bt.g, h_rows, brake, W, self.tau_prev, lo, hi)
        else:
            res = self.qp.solve(tau_bar, bt.g, h_rows, brake, lo=lo, hi=hi)
        tau = res.tau
        if self.observer is not None:
            self.observer.update(bt.f, bt.g, tau, delta_hat, spec.dt)
        if self.gp is not None:
            self.gp.remember(q, dq, tau, minv @ (tau - h))
        return tau, res.mode, res.solve_ns, s

    def _apf(self, q: np.ndarray, ob: ObstacleState) -> np.ndarray:
        """Repulsive force of an artificial potential field (ref. [36]).

        U = eta/2 (1/rho - 1/rho0)^2 for clearance rho < rho0 (rho0 = apf_range),
        rho = |q - p| - r for obstacles and the distance to the half-plane for
        constraints; the force -dU/dq is added to the nominal law.
        """
        sp, geom = self.spec.safety, self.spec.geometry
        force = np.zeros(self.d)
        rho0 = sp.apf_range
        p = q - ob.p
        dist = np.sqrt(np.einsum("ij,ij->i", p, p))
        rho = np.maximum(dist - geom.radii, 1e-3)
        for i in np.nonzero(rho < rho0)[0]:
            force += sp.apf_gain * (1.0 / rho[i] - 1.0 / rho0) / rho[i] ** 2 * p[i] / max(dist[i], 1e-9)
        if geom.con_b.size:
            norms = np.linalg.norm(geom.con_a, axis=1)
            rho_c = np.maximum((geom.con_b - geom.con_a @ q) / norms, 1e-3)
            for i in np.nonzero(rho_c < rho0)[0]:
                force -= sp.apf_gain * (1.0 / rho_c[i] - 1.0 / rho0) / rho_c[i] ** 2 * geom.con_a[i] / norms[i]
        return force

    def state_vector(self) -> np.ndarray:
        """Internal state for digests: v_hat, theta_hat, observer eta."""
        parts = [self.v_hat, self.theta_hat]
        if self.observer is not None:
            parts.append(self.observer.eta)
        return np.concatenate(parts)
