"""The world: true plants, leaders and obstacles, integrated in simulated time.

Pure: :class:`World` holds the true follower states and advances them by one
control period with the torques held (zero-order hold), using fixed-step RK4
with ``plant_substeps`` substeps.  Leaders and obstacles are the scenario's
expressions, evaluated as exact jets (position, velocity, acceleration).  After every
substep the true clearances s_k of every follower are computed (:attr:`World.substep_s`),
so a run's min s covers the plant between control ticks, not only at them.
"""

from __future__ import annotations

import numpy as np

from plant.barriers import geometry_of
from plant.models import make_model
from wire.paths import PathSet
from wire.scenario import Scenario

from .brake import Brake
from .tick import true_s

__all__ = ["World"]


class World:
    """True plants of all followers plus leader and obstacle paths."""

    def __init__(self, sc: Scenario) -> None:
        self.model = make_model(sc.model.kind)
        m, d = len(sc.follower), sc.dof
        self.theta = np.tile(np.asarray(sc.model.true_params, dtype=float), (m, 1))
        self.q = np.array([f.q0 for f in sc.follower], dtype=float)
        self.dq = np.array([f.dq0 if f.dq0 is not None else [0.0] * d for f in sc.follower], dtype=float)
        self.dt = sc.run.control_period_s
        self.substeps = sc.run.plant_substeps
        self.tau_max = float(sc.control.tau_max)
        self.K = float(sc.control.K)
        self.sc = sc
        self._brake: Brake | None = None  # built when first needed (a non-finite torque)
        #: followers whose plant was not integrated on at least once (a non-finite torque or state)
        self.faulted = np.zeros(m, dtype=bool)
        self.fault_ticks = 0
        self.leaders = PathSet([ld.position for ld in sc.leader], d, self.dt)
        self.obstacles = PathSet([ob.position for ob in sc.obstacle], d, self.dt)
        # the obstacles on the substep grid t_k + j h (tabulated like the control grid)
        self._sub_obstacles = PathSet([ob.position for ob in sc.obstacle], d, self.dt / self.substeps)
        self.geom = geometry_of(sc)
        nb = self.geom.radii.size + self.geom.con_b.size
        #: times (substeps,) and true s (substeps, m, nb) at the end of every substep of the last period
        self.substep_t = np.zeros(self.substeps)
        self.substep_s = np.zeros((self.substeps, m, nb))
        self.k = 0

    def _rhs(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return dq, self.model.accel_batch(q, dq, tau, self.theta)

    def advance(self, tau: np.ndarray) -> None:
        """Integrate one control period with torques ``tau`` (m, d) held.

        The actuators saturate at ``tau_max`` whatever the command says (a controller within its
        limits is unaffected, bit for bit).  A row with a non-finite torque gets the brake
        (:class:`world.brake.Brake`) instead; a row whose integrated state is not finite keeps its previous state
        (it is never integrated on).  Both are flagged in :attr:`faulted` and counted in :attr:`fault_ticks`.
        """
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        bad_tau = ~np.isfinite(tau).all(axis=1)
        if bad_tau.any():
            tau = tau.copy()
            if self._brake is None:
                self._brake = Brake(self.sc)
            for i in np.nonzero(bad_tau)[0]:
                tau[i] = self._brake.torque(self.q[i], self.dq[i], self.obstacles.at_tick(self.k))
        h = self.dt / self.substeps
        q, dq = self.q, self.dq
        for sub in range(self.substeps):
            k1q, k1v = self._rhs(q, dq, tau)
            k2q, k2v = self._rhs(q + 0.5 * h * k1q, dq + 0.5 * h * k1v, tau)
            k3q, k3v = self._rhs(q + 0.5 * h * k2q, dq + 0.5 * h * k2v, tau)
            k4q, k4v = self._rhs(q + h * k3q, dq + h * k3v, tau)
            q = q + (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
            dq = dq + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            if self.substep_s.shape[2]:
                j = self.k * self.substeps + sub + 1
                self.substep_t[sub] = j * h
                self.substep_s[sub] = true_s(q, self._sub_obstacles.at_tick(j)[0], self.geom)
        bad_state = ~(np.isfinite(q).all(axis=1) & np.isfinite(dq).all(axis=1))
        if bad_state.any():
            q[bad_state], dq[bad_state] = self.q[bad_state], self.dq[bad_state]
        bad = bad_tau | bad_state
        if bad.any():
            self.faulted |= bad
            self.fault_ticks += int(bad.sum())
        self.q, self.dq = q, dq
        self.k += 1

    def fault_summary(self, follower_ids: list[int]) -> dict:
        """``summary["plant_faults"]``: follower-ticks not integrated as commanded, and which followers."""
        return {"ticks": self.fault_ticks, "followers": [fid for fid, f in zip(follower_ids, self.faulted) if f]}

    @property
    def t(self) -> float:
        return self.k * self.dt
