"""The follower's controller: observer (6), auxiliary variables (7)-(10),
adaptive law (11)-(12) and the safety filter (56), as one pure step function.

``FollowerController.step(k, meas, inbox, obstacles)`` takes the tick, the
follower's measured state, the neighbour messages delivered by tick k (already
delayed by the network) and the obstacle states, and returns the torque.  It
keeps its own history so that, for a neighbour message sent at tick s, it pairs
the neighbour's state with *its own* state at tick s, i.e. q_i(t - T_ij) as in
(6)-(8).  No sockets, no clocks: the in-process runner and the Zenoh agent node
call exactly this code; they time the call themselves.

The safety filter is one of the variants of :mod:`agent.safety.filters`, chosen once at
construction from the variant's parameter struct in ``FollowerSpec.safety``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.safety.filters import SafetyFilter, make_filter
from agent.spec import FollowerSpec, NeighborState, ObstacleState
from plant.qp import SafetyQP

__all__ = ["StepOutput", "FollowerController"]

HISTORY = 4096  # ticks of own history kept (40 s at 100 Hz): older neighbour samples are stale
AHEAD_MAX = 256  # messages from ticks this follower has not stepped yet, kept back (FollowerController._receive)


@dataclass
class StepOutput:
    tau: np.ndarray
    tau_bar: np.ndarray
    s: np.ndarray
    mode: str  # nominal | qp | slack | brake | apf | none
    qp_ns: int  # the solver's own run time (0 without a solve); the caller times the whole step
    stale: int


class FollowerController:
    """One follower's control law; state is private, inputs arrive as arguments."""

    def __init__(self, spec: FollowerSpec) -> None:
        self._init_coupling(spec)
        d = self.d
        self.filter: SafetyFilter = make_filter(spec)
        self.tau_prev = np.zeros(d)
        # the scalar law of d = 2 (_step2) when the model offers its regressor products in floats
        law2 = getattr(spec.model, "regress2", None)
        self._law2 = law2 if d == 2 and self.lo.size == 3 and law2 is not None else None
        self._box = (self.lo.tolist(), self.hi.tolist())

    def _init_coupling(self, spec: FollowerSpec) -> None:
        """The state every law on the delayed graph keeps: the estimates, the own history that pairs
        each neighbour sample with the own state of its tick, the newest sample per in-neighbour."""
        self.spec = spec
        d = spec.model.dof
        self.d = d
        self.v_hat = np.array(spec.v0, dtype=float)
        self.theta_hat = np.array(spec.theta0, dtype=float)
        self.lo = spec.theta_bounds[:, 0].copy()
        self.hi = spec.theta_bounds[:, 1].copy()
        # own history, one row per tick: [q, dq, v_hat] (the pairing of (6)-(8))
        self.hist = np.zeros((HISTORY, 3 * d))
        # newest message per in-neighbour, rows [q, dq, v] in spec.neighbors order; seq -1 = none yet
        self._nbr_row = {nid: r for r, nid in enumerate(spec.neighbors)}
        self._nbr = np.zeros((len(spec.neighbors), 3 * d))
        self._nbr_seq = [-1] * len(spec.neighbors)
        self._ahead: list[NeighborState] = []  # messages stamped after the tick being stepped (_receive)
        self._k_last: int | None = None  # the last tick stepped (the integrators' period, _period)
        # the longest stretch (6) and (12) integrate in one step: forward Euler of (6) stays stable
        # (lam * in-degree * h < 1) with a factor 2 to spare
        self._h_max = 0.5 / (max(spec.gains.lam, 1e-12) * max(1, len(spec.neighbors)))

    def published_state(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the neighbours' law reads at this tick: the measured (q, dq) and the observer's v_hat."""
        return q, dq, self.v_hat

    @property
    def qp(self) -> SafetyQP | None:
        """The filter's QP (None for apf and none); benchmarks trace its solves."""
        return self.filter.qp

    # -- the control law ------------------------------------------------------------
    def _coupling(self, k: int) -> tuple[np.ndarray, int]:
        """Sums of (7), (10) and (6) over the neighbour samples held at tick k: [pos, vel, obs].

        Each neighbour sample sent at tick s is paired with the own state of tick s.
        A neighbour never heard from contributes nothing (no information, no term); one
        whose newest sample is older than the history is stale and dropped.
        """
        seqs = self._nbr_seq
        if seqs and min(seqs) >= 0 and k - min(seqs) < HISTORY:  # the common case: every neighbour fresh
            return np.add.reduce(self.hist[[sq % HISTORY for sq in seqs]] - self._nbr, axis=0), 0
        rows = [r for r, sq in enumerate(seqs) if sq >= 0 and k - sq < HISTORY]
        known = sum(1 for sq in seqs if sq >= 0)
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

    def _period(self, k: int) -> float:
        """The time the observer (6) and the adaptive law (12) integrate over at tick ``k``: one period, or
        -- after ticks skipped in real time -- the time since the last step (at most ``_h_max``).

        Stepping the integrators by one period per step while the run moved several would slow the
        leaders' velocity estimate to the share of ticks stepped (a starved real-time follower falls
        out of the hull: v_hat integrates a third of the time at 3 periods per step).
        """
        last, self._k_last = self._k_last, k
        if last is None or k <= last + 1:
            return self.spec.dt
        return min((k - last) * self.spec.dt, max(self._h_max, self.spec.dt))

    def rejoin(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Start a restarted controller from the measured state of the tick it rejoins at.

        A controller that joins a running swarm has no past: its observer starts from the
        measured velocity (v_hat = dq) and its whole own history from the measured state, so
        that neighbour samples sent before it rejoined are paired with that state rather than
        with zeros; the estimate theta_hat starts from the nominal parameters as at tick 0.
        """
        self.v_hat = np.array(dq, dtype=float)
        self.hist[:] = np.concatenate([np.asarray(q, dtype=float), self.v_hat, self.v_hat])
        self.tau_prev = np.zeros(self.d)
        self._k_last = None

    def plant_held(self, tau_held: np.ndarray) -> None:
        """The torque the plant was driven by over the period that ends at the next step's measurement
        (the world's ``TickMsg.tau_held``: this follower's command, an older one the world held, or the
        world's brake).  A filter that learns from the plant's response (its observer, set-membership)
        closes that period with it instead of with the torque it sent; without a call it uses what it sent."""
        if hasattr(self.filter, "plant_tau"):
            self.filter.plant_tau = np.array(tau_held, dtype=float)  # type: ignore[union-attr]

    def step(self, k: int, q: np.ndarray, dq: np.ndarray, inbox: list[NeighborState], obstacles: ObstacleState) -> StepOutput:
        """Compute the torque for tick ``k`` from measured (q, dq) and delivered messages."""
        if self._law2 is not None:
            return self._step2(k, q, dq, inbox, obstacles)
        spec, g = self.spec, self.spec.gains
        t = k * spec.dt
        dt = self._period(k)
        d = self.d
        row = self.hist[k % HISTORY]
        row[:d] = q
        row[d : 2 * d] = dq
        row[2 * d :] = self.v_hat
        self._receive(inbox, k)
        sums, stale = self._coupling(k)
        pos, vel, obs = sums[:d], sums[d : 2 * d], sums[2 * d :]
        vdot = -g.lam * obs  # observer (6)
        zeta_d = self.v_hat - g.sigma * pos  # (7)
        zeta_dd = vdot - g.sigma * vel  # (10)
        theta_err = dq - zeta_d  # (8): vartheta
        model = spec.model
        Y = model.regressor(q, dq, zeta_dd, zeta_d)  # Y(q, dq, x = zeta'', y = zeta') of (9)
        tau_bar = -g.K * theta_err + Y @ self.theta_hat  # (11)
        out = self.filter.apply(t, q, dq, tau_bar, obstacles, self.tau_prev)
        tau = out.tau
        # adaptive law (12) with projection onto the known box (keeps V* non-increasing)
        self.theta_hat = np.minimum(np.maximum(self.theta_hat - dt * g.Xi * (Y.T @ theta_err), self.lo), self.hi)
        self.v_hat = self.v_hat + dt * vdot
        self.tau_prev = tau
        return StepOutput(tau, tau_bar, out.s, out.mode, out.qp_ns, stale)

    def _receive(self, inbox: list[NeighborState], k: int) -> None:
        """Keep the newest delivered message of each in-neighbour (rows [q, dq, v]) sent by tick ``k``.

        A message stamped with a later tick than ``k`` is kept back until a step at or after its tick
        (``_ahead``).  Only a real-time follower that is behind its neighbours gets one (its step for
        tick k runs after the wall time of later ticks, and the delay line releases by wall time): its
        own state of that tick does not exist yet, and pairing it with the history row of that index
        -- the state of HISTORY ticks earlier -- fed a difference of tens of units into (7) and spun
        the swarm up (a 300 s real-time run at 1.3x speed on a loaded host: 556 units/s).
        """
        d = self.d
        if self._ahead:
            due = [m for m in self._ahead if m.seq <= k]
            if due:
                self._ahead = [m for m in self._ahead if m.seq > k]
                inbox = due + list(inbox)
        for msg in inbox:
            r = self._nbr_row.get(msg.sender)
            if r is not None and msg.seq > k:
                if len(self._ahead) >= AHEAD_MAX:
                    self._ahead.pop(0)  # the oldest: a newer one of the same sender supersedes it anyway
                self._ahead.append(msg)
                continue
            if r is not None and msg.seq > self._nbr_seq[r]:
                self._nbr_seq[r] = msg.seq
                nrow = self._nbr[r]
                nrow[:d] = msg.q
                nrow[d : 2 * d] = msg.dq
                nrow[2 * d :] = msg.v

    def _step2(self, k: int, q: np.ndarray, dq: np.ndarray, inbox: list[NeighborState],
               obstacles: ObstacleState) -> StepOutput:
        """:meth:`step` for d = 2: the law (6)-(12) in Python floats, the operations of the reference in its order.

        Two dozen numpy calls on 2-vectors cost several times their arithmetic; the only
        rounding that may differ is that of the regressor products (numpy may fuse them),
        ``tests/unit/agent/law/test_control_fast.py`` compares both paths (Hypothesis, 1e-12).
        """
        spec, g = self.spec, self.spec.gains
        dt = self._period(k)
        q1, q2 = q.tolist()
        d1, d2 = dq.tolist()
        v1, v2 = self.v_hat.tolist()
        self.hist[k % HISTORY] = (q1, q2, d1, d2, v1, v2)
        self._receive(inbox, k)
        sums, stale = self._coupling(k)
        p1, p2, w1, w2, o1, o2 = sums.tolist()
        lam, sigma = -g.lam, g.sigma
        vd1, vd2 = lam * o1, lam * o2  # observer (6)
        z1, z2 = v1 - sigma * p1, v2 - sigma * p2  # (7)
        zz1, zz2 = vd1 - sigma * w1, vd2 - sigma * w2  # (10)
        e1, e2 = d1 - z1, d2 - z2  # (8)
        th = self.theta_hat.tolist()
        yt1, yt2, ye1, ye2, ye3 = self._law2(q2, d1, d2, zz1, zz2, z1, z2, th, e1, e2)
        nk = -g.K
        tau_bar = np.array([nk * e1 + yt1, nk * e2 + yt2])  # (11)
        out = self.filter.apply(k * spec.dt, q, dq, tau_bar, obstacles, self.tau_prev)
        gain = dt * g.Xi  # adaptive law (12), projected onto the box
        (l1, l2, l3), (h1, h2, h3) = self._box
        self.theta_hat = np.array([min(max(th[0] - gain * ye1, l1), h1), min(max(th[1] - gain * ye2, l2), h2),
                                   min(max(th[2] - gain * ye3, l3), h3)])
        self.v_hat = np.array([v1 + dt * vd1, v2 + dt * vd2])
        self.tau_prev = out.tau
        return StepOutput(out.tau, tau_bar, out.s, out.mode, out.qp_ns, stale)

    def state_vector(self) -> np.ndarray:
        """Internal state for digests: v_hat, theta_hat, observer eta."""
        return np.concatenate([self.v_hat, self.theta_hat, *self.filter.state()])
