"""The safe behaviour's torque: a brake that slows the plant along its own velocity.

The world brakes a follower's plant when its controller is lost, silent or late near a
barrier (:mod:`world.supervision`, :mod:`world.hold`).  The brake used to be the joint
damper ``clip(-K dq, +-tau_max)``.  It takes energy out, but with an anisotropic inertia it
also turns the velocity: ``ddq = -K M^{-1} dq`` is not parallel to ``dq``.  A planar2 arm
sliding along ob1 at 0.33 units/s (``M`` has a condition number of about 8 on paper.toml's
box) came out of one braked period moving at 0.116 units/s *towards* it (it had no normal
speed before), and followers braked every few periods near ob1 ended up inside it (a
realtime run on an overloaded machine; docs/transport.md, session 12).

The brake here is ``tau = -sigma K Mhat(q) dq``, ``Mhat`` the inertia of the centre of the
scenario's parameter box (the box is what the scenario states about the plant), and
``sigma = min(1, tau_max / |K Mhat dq|_inf)`` scaling the torque as a whole into the
actuators' box, so that saturation does not turn it either.  With ``M^{-1} Mhat`` near the
identity the plant decelerates along ``dq``.  What bounds its stopping distance (for the
hold guard): the kinetic energy ``E = dq^T M dq / 2`` of an Euler-Lagrange plant changes as
``E' = dq^T (tau - G)`` (``M' - 2C`` is skew), so with ``G = 0``::

    E' = -sigma K dq^T Mhat dq <= -2 K gamma E          (linear: sigma = 1)
    E' <= -(tau_max lam_hat / beta) |dq|                 (saturated)

with ``gamma = inf lambda_min(M^{-1} Mhat)`` (generalised eigenvalues, over the box and the
configurations), ``lam_hat = inf lambda_min(Mhat)`` and ``beta = sup |Mhat|_(2 -> inf)``; the
brake is linear while ``|dq| <= v_s = tau_max / (K beta)``, which ``E <= m_min v_s^2 / 2``
guarantees (``m_min, m_max``: the extreme eigenvalues of ``M`` over the box).  The distance
covered is then at most ``beta (E - E_s) / (tau_max lam_hat)`` saturated and
``sqrt(2 E_s / m_min) / (K gamma)`` linear (:meth:`Brake.stopping_distance`).  Where the
box centre's inertia is not positive definite the joint damper is kept (``Mhat = I``).
"""

from __future__ import annotations

import math

import numpy as np

from agent.models import ELModel, make_model
from wire.scenario import Scenario

__all__ = ["Brake", "inertia_bounds"]

_Q_GRID = 73  # configurations q2 in [0, 2 pi) (planar2: M depends on q2 only), as world.hold
_PARAM_POINTS = 5  # grid points per parameter axis of the box (its vertices included)


def _box(sc: Scenario) -> np.ndarray:
    truth = np.asarray(sc.model.true_params, dtype=float)
    return np.asarray(sc.model.param_bounds, dtype=float) if sc.model.param_bounds is not None \
        else np.stack([truth, truth], axis=1)  # no box stated: the plant the world integrates


def _configurations(model: ELModel) -> list[np.ndarray]:
    if model.name == "planar2":  # M depends on q2 only
        return [np.array([0.0, q2]) for q2 in np.linspace(0.0, 2.0 * np.pi, _Q_GRID, endpoint=False)]
    return [np.zeros(model.dof)]  # the point mass: M does not depend on q


def inertia_bounds(model: ELModel, box: np.ndarray, theta_hat: np.ndarray) -> dict[str, float]:
    """``m_min, m_max, gamma, lam_hat, beta`` (module docstring) by a grid over the box and configurations."""
    axes = [np.linspace(lo, hi, _PARAM_POINTS) if hi > lo else np.array([lo]) for lo, hi in box]
    grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    b = {"m_min": math.inf, "m_max": 0.0, "gamma": math.inf, "lam_hat": math.inf, "beta": 0.0}
    for q in _configurations(model):
        minv, _ = model.minv_h_many(q, np.zeros(model.dof), grid)
        sv = np.linalg.svd(minv, compute_uv=False)  # M^{-1} is symmetric: its eigenvalues
        b["m_min"] = min(b["m_min"], 1.0 / float(sv.max()))
        b["m_max"] = max(b["m_max"], 1.0 / float(sv.min()))
        Mh = model.M(q, theta_hat)
        lam = np.linalg.eigvalsh(Mh)
        b["lam_hat"] = min(b["lam_hat"], float(lam.min()))
        b["beta"] = max(b["beta"], float(np.sqrt((Mh * Mh).sum(axis=1)).max()))  # the largest row norm
        # M^{-1} Mhat is similar to the symmetric M^{-1/2} Mhat M^{-1/2}: real eigenvalues
        b["gamma"] = min(b["gamma"], float(np.linalg.eigvals(minv @ Mh).real.min()))
    return b


class Brake:
    """The world's braking torque for one scenario (see the module docstring)."""

    def __init__(self, sc: Scenario) -> None:
        self.model = make_model(sc.model.kind)
        self.K = float(sc.control.K)
        self.tau_max = float(sc.control.tau_max)
        box = _box(sc)
        self.theta_hat = box.mean(axis=1)
        self.bounds = inertia_bounds(self.model, box, self.theta_hat)
        #: whether the brake uses the box centre's inertia (else the joint damper, Mhat = I)
        self.inertial = self.bounds["lam_hat"] > 0.0 and self.bounds["gamma"] > 0.0

    @property
    def law(self) -> str:
        """The law, as the run's summary states it."""
        inertia = "Mhat(q) " if self.inertial else ""
        return f"tau = -sigma K {inertia}dq, sigma = min(1, tau_max / |K {inertia}dq|_inf)"

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The brake for a plant at (q, dq); a non-finite state gets zero torque (nothing to brake with)."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return np.zeros_like(dq)
        tau = -self.K * (self.model.M(q, self.theta_hat) @ dq if self.inertial else dq)
        peak = float(np.abs(tau).max()) if tau.size else 0.0
        return tau * (self.tau_max / peak) if peak > self.tau_max else tau

    def stopping_distance(self, speed: float) -> float:
        """An upper bound on the distance the brake lets a plant moving at ``speed`` cover (G = 0;
        the inertial brake only: :class:`world.hold.HoldGuard` has the joint damper's own bound)."""
        b = self.bounds
        if self.K <= 0.0:
            return math.inf
        e1 = 0.5 * b["m_max"] * speed * speed
        v_s = self.tau_max / (self.K * b["beta"])
        e_s = 0.5 * b["m_min"] * v_s * v_s
        saturated = max(e1 - e_s, 0.0) * b["beta"] / (self.tau_max * b["lam_hat"])
        linear = math.sqrt(2.0 * min(e1, e_s) / b["m_min"]) / (self.K * b["gamma"])
        return saturated + linear
