"""The world: true plants, leaders and obstacles, integrated in simulated time.

Pure: :class:`World` holds the true follower states and advances them by one
control period with the torques held (zero-order hold), using fixed-step RK4
with ``plant_substeps`` substeps.  Leaders and obstacles are the scenario's
expressions, evaluated as exact jets (position, velocity, acceleration).
"""

from __future__ import annotations

import numpy as np

from agent.models import make_model
from wire.paths import PathSet
from wire.scenario import Scenario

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
        self.leaders = PathSet([ld.position for ld in sc.leader], d, self.dt)
        self.obstacles = PathSet([ob.position for ob in sc.obstacle], d, self.dt)
        self.k = 0

    def _rhs(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return dq, self.model.accel_batch(q, dq, tau, self.theta)

    def advance(self, tau: np.ndarray) -> None:
        """Integrate one control period with torques ``tau`` (m, d) held."""
        h = self.dt / self.substeps
        q, dq = self.q, self.dq
        for _ in range(self.substeps):
            k1q, k1v = self._rhs(q, dq, tau)
            k2q, k2v = self._rhs(q + 0.5 * h * k1q, dq + 0.5 * h * k1v, tau)
            k3q, k3v = self._rhs(q + 0.5 * h * k2q, dq + 0.5 * h * k2v, tau)
            k4q, k4v = self._rhs(q + h * k3q, dq + h * k3v, tau)
            q = q + (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
            dq = dq + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        self.q, self.dq = q, dq
        self.k += 1

    @property
    def t(self) -> float:
        return self.k * self.dt
