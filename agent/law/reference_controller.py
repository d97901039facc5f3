"""The follower of the ``reference`` filter: containment on virtual states, safety on a certified
reference with committed plans, the paper's adaptive law tracking the reference.

One step context flows through three parts, each with its own parameters, state and tests:

1. **target** (this module): the paper's observer (6) and auxiliary velocity (7) run on the
   followers' *virtual* states x_i instead of their measured positions,

       x_i' = zeta_i' = v_hat_i - sigma sum_j (x_i(t - T_ij) - x_j(t - T_ij)),
       v_hat_i' = -lambda sum_j (v_hat_i(t - T_ij) - v_hat_j(t - T_ij)),

   with x_j = q_j, v_hat_j = dq_j for a leader.  This is the paper's closed loop (6)-(8) with
   perfect tracking (vartheta = 0), so Theorem 1's error system (21)-(22) applies unchanged and
   x_i converges to the containment target -(L1^-1 L2 (x) I) q_L under the delays of Assumption 2.
   A follower held back by an obstacle does not drag its neighbours: they see its x, not its q.
2. **reference** (:class:`agent.safety.committed.CommittedPlanner`): a double integrator r_i with
   bounded speed and acceleration that follows a committed plan; a plan is committed only if it
   solves and a fine clearance check of the continuous plan passes, and every plan ends at rest in
   a haven, so r_i is always on a verified safe plan (induction; no slack, no brake).
3. **tracker** (:mod:`agent.law.tracking_pd`): the adaptive law (11)-(12) feeding forward the
   reference's own motion, with an inertia-weighted PD on the tracking error; the tube certificate
   (:mod:`agent.safety.tube_pd`) bounds |q_i - r_i| <= rho over the whole parameter box, and every
   barrier is inflated by rho.

The published state is the virtual one, ``(x_i, x_i', v_hat_i)``: the neighbours' law reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.law.controller import HISTORY, FollowerController, StepOutput
from agent.law.tracking import mhat2
from agent.law.tracking_pd import tracking_step, tracking_step2
from agent.safety.tube import TrackingGains
from agent.safety.committed import CommittedPlanner
from agent.spec import FollowerSpec, NeighborState, ObstacleState
from plant.barriers import safety_terms

__all__ = ["ReferenceParams", "ReferenceController"]


@dataclass(frozen=True)
class ReferenceParams:
    """The ``reference`` filter's parts, built once per follower by :mod:`agent.setup`.

    ``planner`` is a factory: each controller builds its own planner (its state is its own)."""

    gains: TrackingGains
    rho: float  # the certified tube radius every barrier is inflated by (agent.safety.tube_pd)
    planner: object  # callable () -> CommittedPlanner
    theta_c: np.ndarray  # the box centre: the model of the inertia-weighted gain Mhat = M(q, theta_c)


class ReferenceController(FollowerController):
    """One follower under the ``reference`` filter; state is private, inputs arrive as arguments."""

    def __init__(self, spec: FollowerSpec) -> None:
        self._init_coupling(spec)
        params = spec.safety
        assert isinstance(params, ReferenceParams)
        self.params = params
        self.planner: CommittedPlanner = params.planner()  # type: ignore[operator]
        self.box = spec.theta_bounds
        self.filter = None  # type: ignore[assignment]
        self.tau_prev = np.zeros(self.d)
        self.x = np.zeros(self.d)  # virtual state (the containment target), set at the first step
        self.xd = np.zeros(self.d)
        self._started = False
        self._rejoin: tuple[np.ndarray, np.ndarray] | None = None
        # the law in Python floats for d = 2 models with three parameters (agent.law.tracking_pd.tracking_step2)
        fast = self.d == 2 and self.lo.size == 3 and hasattr(spec.model, "regress2")
        self._mh = mhat2(spec.model, params.theta_c) if fast else None
        self._box2 = (self.lo.tolist(), self.hi.tolist())

    @property
    def qp(self) -> None:  # type: ignore[override]
        """No safety QP: the plan QP belongs to the planner (benchmarks time it there)."""
        return None

    def published_state(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the neighbours' law reads: the virtual state (x, x', v_hat), not the measured one."""
        if not self._started:
            return np.asarray(q, dtype=float), np.zeros(self.d), self.v_hat
        return self.x, self.xd, self.v_hat

    def rejoin(self, q: np.ndarray, dq: np.ndarray) -> None:
        """A restarted follower starts its virtual state and its reference from what it measures."""
        super().rejoin(q, dq)
        self.x = np.array(q, dtype=float)
        self.xd = np.zeros(self.d)
        self.hist[:] = np.concatenate([self.x, self.xd, self.v_hat])
        self._rejoin = (np.array(q, dtype=float), np.array(dq, dtype=float))
        self._started = False  # the reference restarts at the next step, from the tick it rejoins at

    def plant_held(self, tau_held: np.ndarray) -> None:
        """The tracking law does not learn from the held torque (its tube covers the box)."""

    def step(self, k: int, q: np.ndarray, dq: np.ndarray, inbox: list[NeighborState], obstacles: ObstacleState) -> StepOutput:
        """The torque for tick ``k`` from the measured (q, dq), the delivered messages and the obstacles."""
        spec, g = self.spec, self.spec.gains
        t = k * spec.dt
        if not self._started:
            if self._rejoin is None:
                self.x = np.array(q, dtype=float)
            # the first plan from the measured position (at rest at a start; a restarted follower
            # that is still moving is outside its tube until it settles: no guarantee then)
            self.planner.initial_plan(np.array(q, dtype=float), t)
            self._rejoin = None
            self._started = True
        dt = self._period(k)
        d = self.d
        row = self.hist[k % HISTORY]
        row[:d] = self.x
        row[d : 2 * d] = self.xd
        row[2 * d :] = self.v_hat
        self._receive(inbox, k)
        sums, stale = self._coupling(k)
        pos, obs = sums[:d], sums[2 * d :]
        vdot = -g.lam * obs  # observer (6) on the virtual states
        zeta_d = self.v_hat - g.sigma * pos  # (7) on the virtual states: the target's velocity
        commits, rejections = self.planner.commits, self.planner.rejections
        r, dr, ddr = self.planner.step(t, self.x, zeta_d)
        p = self.params
        if self._mh is not None:
            t1, t2, _, _, th = tracking_step2(spec.model, q.tolist(), dq.tolist(), r.tolist(), dr.tolist(), ddr.tolist(),
                                              self.theta_hat.tolist(), self._mh, self._box2, p.gains, dt)
            m = g.tau_max  # the certificate bounds the demand below tau_max: the clip is the actuator's
            tau = np.array([min(max(t1, -m), m), min(max(t2, -m), m)])
            theta_next = np.array(th)
        else:
            tau, _s, theta_next = tracking_step(spec.model, q, dq, r, dr, ddr, self.theta_hat, p.theta_c, self.box,
                                                p.gains, dt)
            tau = np.clip(tau, -g.tau_max, g.tau_max)
        s = safety_terms(q, dq, obstacles.p, obstacles.v, obstacles.a, spec.geometry)[0]
        self.theta_hat = theta_next
        self.v_hat = self.v_hat + dt * vdot
        self.x = self.x + dt * zeta_d
        self.xd = zeta_d
        self.tau_prev = tau
        # plan: a candidate committed; kept: candidates rejected, the committed plan runs on; track
        mode = "plan" if self.planner.commits > commits else ("kept" if self.planner.rejections > rejections else "track")
        return StepOutput(tau, tau, s, mode, 0, stale)

    def state_vector(self) -> np.ndarray:
        """Internal state for digests: v_hat, theta_hat, the virtual state, the committed plan."""
        return np.concatenate([self.v_hat, self.theta_hat, self.x, self.xd, self.planner.state()])
