"""The safe behaviour's torque: a brake that slows the plant along its own velocity.

The world brakes a follower's plant when its controller is lost, silent or late near a
barrier (:mod:`world.supervision`, :mod:`world.hold`).  Why not the joint damper
``clip(-K dq, +-tau_max)``: it takes energy out, but with an anisotropic inertia it
also turns the velocity: ``ddq = -K M^{-1} dq`` is not parallel to ``dq``.  A planar2 arm
sliding along ob1 at 0.33 units/s (the eigenvalues of ``M`` span 0.07-2.3 over paper.toml's
box) came out of one braked period moving at 0.116 units/s *towards* it (it had no normal
speed before), and followers braked every few periods near ob1 ended up inside it (a
realtime run on an overloaded machine).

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

Near a barrier
--------------
``Mhat`` is not the true inertia, so the damper alone still turns the velocity: by a quarter
of the joint damper's turn on that follower, and braking every second period of an overloaded
run still drove followers into ob1.  Near a barrier -- one within the damper's stopping
distance plus what the clearance's own approach covers, ``max(-h', 0) / K`` -- the damper
is therefore filtered like a command (PIQP, :class:`plant.qp.SafetyQP`) by the rows::

    h'' = alpha + n . M_v^{-1} (tau - h_v)  >=  -K h'      for every vertex v of the box

which make the approach decay at least as fast as a damper's: h' >= h'(0) e^{-K t}, so h
falls by at most ``max(-h'(0), 0) / K``, and a clearance not approached is never turned
into one that is.  Where the box's torque cannot keep them (the slack QP) nothing more is
claimed (counted in :attr:`Brake.unkept`).  The hold guard's reach still bounds the plain
damper.  The filter only pushes along the near barriers' outward normals, so it never
shortens their clearance, but its path near another barrier is not in that bound.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from plant.barriers import distance_terms, geometry_of
from plant.models import ELModel, make_model
from plant.qp import SafetyQP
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
        self.geom = geometry_of(sc)
        # the box's vertices: the rows below hold for each (as the filter's vertex rows)
        self.vertices = np.array(list(itertools.product(*[sorted({lo, hi}) for lo, hi in box])), dtype=float)
        nb, nv = self.geom.n_barriers, self.vertices.shape[0]
        self.qp = SafetyQP(self.model.dof, nb * nv, self.tau_max, 1e6) if nb else None
        self.lo, self.hi = -self.tau_max * np.ones(self.model.dof), self.tau_max * np.ones(self.model.dof)
        #: brake calls whose barrier rows were active / could not all be kept (the slack QP or the fallback)
        self.guarded = 0
        self.unkept = 0

    @property
    def law(self) -> str:
        """The law, as the run's summary states it."""
        inertia = "Mhat(q) " if self.inertial else ""
        return f"tau = -sigma K {inertia}dq, sigma = min(1, tau_max / |K {inertia}dq|_inf)"

    def damper(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``-sigma K Mhat(q) dq`` alone; a non-finite state gets zero torque (nothing to brake with)."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return np.zeros_like(dq)
        tau = -self.K * (self.model.M(q, self.theta_hat) @ dq if self.inertial else dq)
        peak = float(np.abs(tau).max()) if tau.size else 0.0
        return tau * (self.tau_max / peak) if peak > self.tau_max else tau

    def torque(self, q: np.ndarray, dq: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
               ) -> np.ndarray:
        """The brake for a plant at (q, dq) among the obstacles ``ob`` (p, v, a; None: the damper alone).

        Near a barrier the damper is filtered so that the clearance's approach decays at least as fast
        as a damper's, for every vertex of the box: ``h'' >= -K h'`` (module docstring, "Near a barrier").
        """
        tau = self.damper(q, dq)
        if ob is None or self.qp is None or not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return tau
        h, hd, alpha, n = distance_terms(q, dq, *ob, self.geom)
        # a barrier the damper's path and the approach itself cannot reach needs no row
        near = h <= self.stopping_distance(float(np.linalg.norm(dq))) + np.maximum(-hd, 0.0) / self.K
        if not near.any():
            return tau
        self.guarded += 1
        minv_v, h_v = self.model.minv_h_many(q, dq, self.vertices)  # (V, d, d), (V, d)
        # alpha + n . M_v^{-1} (tau - h_v) >= -K h'   <=>   -n M_v^{-1} tau <= alpha + K h' - n M_v^{-1} h_v
        nm = np.einsum("jd,vde->jve", n, minv_v)
        G = -nm
        rhs = alpha[:, None] + self.K * hd[:, None] - np.einsum("jve,ve->jv", nm, h_v)
        G[~near], rhs[~near] = np.nan, np.nan  # non-finite rows drop out of the QP
        res = self.qp.solve(tau, G.reshape(-1, self.model.dof), rhs.ravel(), tau, lo=self.lo, hi=self.hi)
        if res.mode != "qp" and res.mode != "nominal":
            self.unkept += 1
        return res.tau

    def stopping_distance(self, speed: float) -> float:
        """An upper bound on the distance the damper lets a plant moving at ``speed`` cover (G = 0, the
        Coriolis drift neglected for the joint damper, as :class:`world.hold.HoldGuard` does)."""
        b = self.bounds
        if self.K <= 0.0:
            return math.inf
        if not self.inertial:  # the joint damper: |dq| decays at the rate K / m_max at least
            v_s = self.tau_max / self.K
            return (max(speed * speed - v_s * v_s, 0.0) * b["m_max"] / (2.0 * self.tau_max)
                    + min(speed, v_s) * b["m_max"] / self.K)
        e1 = 0.5 * b["m_max"] * speed * speed
        v_s = self.tau_max / (self.K * b["beta"])
        e_s = 0.5 * b["m_min"] * v_s * v_s
        saturated = max(e1 - e_s, 0.0) * b["beta"] / (self.tau_max * b["lam_hat"])
        linear = math.sqrt(2.0 * min(e1, e_s) / b["m_min"]) / (self.K * b["gamma"])
        return saturated + linear
