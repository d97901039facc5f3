"""Safety filter variants: one small class per variant behind one interface.

Like cvxpy's one class per solver, each variant owns its parameters (a frozen
struct built from the scenario's ``[safety]`` table), builds what it needs once
and maps one control step to ``FilterOutput``::

    ob-cbf   ObCbfFilter    observer (53) + robust margin, QP (56)         (default)
    n-cbf    NCbfFilter     nominal model only (Delta_hat = 0, N = 0)
    r-cbf    RCbfFilter     the condition for every parameter vector of a box grid
    gp-cbf   GpCbfFilter    GP regression of the acceleration residual
    apf      ApfFilter      artificial potential field added to the nominal torque
    none     NoFilter       saturated nominal torque

The variant is chosen once, by :func:`make_filter` through :data:`FILTERS` (keyed by
the scenario's filter name); the step never compares strings.  The QP
(``plant.qp.SafetyQP``) and the barrier rows (``agent.safety.filter_base.BarrierRows``) are
shared; the default variant lives in ``agent.safety.obcbf``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable

import numpy as np

from agent.safety.filter_base import BarrierParams, FilterOutput, QPFilter, QPParams, SafetyFilter, clip_or_brake
from agent.safety.obcbf import DerivedMargins, ObCbfFilter, ObCbfParams
from agent.safety.uncertainty import GPResidual, parameter_grid, robust_rows
from plant.barriers import safety_terms

if TYPE_CHECKING:
    from agent.spec import FollowerSpec, ObstacleState

__all__ = [
    "BarrierParams", "QPParams", "ObCbfParams", "NCbfParams", "RCbfParams", "GpCbfParams", "ApfParams", "NoneParams",
    "DerivedMargins", "FilterParams", "FilterOutput", "SafetyFilter", "FILTERS", "make_filter", "params_from_safety",
]


# -- parameters, one struct per variant ---------------------------------------------------
@dataclass(frozen=True)
class NCbfParams:
    barrier: BarrierParams
    qp: QPParams
    name: str = "n-cbf"


@dataclass(frozen=True)
class RCbfParams:
    barrier: BarrierParams
    qp: QPParams
    grid_points: int = 3
    name: str = "r-cbf"


@dataclass(frozen=True)
class GpCbfParams:
    barrier: BarrierParams
    qp: QPParams
    window: int
    lengthscale: float
    beta: float
    noise: float
    name: str = "gp-cbf"


@dataclass(frozen=True)
class ApfParams:
    gain: float
    range: float
    name: str = "apf"


@dataclass(frozen=True)
class NoneParams:
    name: str = "none"


FilterParams = ObCbfParams | NCbfParams | RCbfParams | GpCbfParams | ApfParams | NoneParams


def params_from_safety(s: object) -> FilterParams:
    """The variant's parameter struct from a scenario's ``[safety]`` table (``wire.scenario.Safety``)."""
    bp = BarrierParams(kind=s.barrier, alpha1=s.ecbf_alpha[0], alpha0=s.ecbf_alpha[1],  # type: ignore[attr-defined]
                       xi=s.xi, delta=s.delta, iota=s.iota)  # type: ignore[attr-defined]
    qp = QPParams(slack_penalty=s.slack_penalty)  # type: ignore[attr-defined]
    name = s.filter  # type: ignore[attr-defined]
    if name not in FILTERS:
        raise ValueError(f"unknown filter {name!r}")
    if name == "ob-cbf":
        # unset k1: the paper's 5 (fixed margins); agent.setup makes it 1/T with the derived margins,
        # which it adds per follower
        ob = s.obcbf  # type: ignore[attr-defined]
        k1 = 5.0 if ob.k1 is None else ob.k1
        return ObCbfParams(replace(bp, recover=True), qp, k1=k1, l_delta=ob.l_delta, eps0=ob.eps0, input_robust=ob.input_robust)
    if name == "n-cbf":
        return NCbfParams(bp, qp)
    if name == "r-cbf":
        return RCbfParams(bp, qp)
    if name == "gp-cbf":
        return GpCbfParams(bp, qp, window=s.gp_window, lengthscale=s.gp_lengthscale, beta=s.gp_beta,  # type: ignore[attr-defined]
                           noise=s.gp_noise)  # type: ignore[attr-defined]
    if name == "apf":
        return ApfParams(gain=s.apf_gain, range=s.apf_range)  # type: ignore[attr-defined]
    return NoneParams()


# -- the variants -----------------------------------------------------------------------------
class NoFilter:
    """``none``: the nominal torque, saturated at the actuator limit (a non-finite one brakes)."""

    name = "none"
    qp = None

    def __init__(self, spec: FollowerSpec, params: NoneParams) -> None:
        self.geom, self.tau_max, self.K = spec.geometry, spec.gains.tau_max, spec.gains.K

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        s = safety_terms(q, dq, ob.p, ob.v, ob.a, self.geom)[0]
        tau, mode = clip_or_brake(tau_bar, dq, self.K, self.tau_max, "none")
        return FilterOutput(tau, mode, 0, s)

    def state(self) -> list[np.ndarray]:
        return []


class ApfFilter:
    """``apf``: the repulsive force of an artificial potential field (ref. [36]) added to tau_bar.

    U = eta/2 (1/rho - 1/rho0)^2 for clearance rho < rho0 (rho0 = apf_range),
    rho = |q - p| - r for obstacles and the distance to the half-plane for
    constraints; the force -dU/dq is added to the nominal law.  A non-finite sum brakes.
    """

    name = "apf"
    qp = None

    def __init__(self, spec: FollowerSpec, params: ApfParams) -> None:
        self.p, self.geom, self.tau_max, self.d = params, spec.geometry, spec.gains.tau_max, spec.model.dof
        self.K = spec.gains.K

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        s = safety_terms(q, dq, ob.p, ob.v, ob.a, self.geom)[0]
        tau, mode = clip_or_brake(tau_bar + self._force(q, ob), dq, self.K, self.tau_max, "apf")
        return FilterOutput(tau, mode, 0, s)

    def _force(self, q: np.ndarray, ob: ObstacleState) -> np.ndarray:
        geom, gain, rho0 = self.geom, self.p.gain, self.p.range
        force = np.zeros(self.d)
        p = q - ob.p
        dist = np.sqrt(np.einsum("ij,ij->i", p, p))
        rho = np.maximum(dist - geom.radii, 1e-3)
        for i in np.nonzero(rho < rho0)[0]:
            force += gain * (1.0 / rho[i] - 1.0 / rho0) / rho[i] ** 2 * p[i] / max(dist[i], 1e-9)
        if geom.con_b.size:
            norms = np.linalg.norm(geom.con_a, axis=1)
            rho_c = np.maximum((geom.con_b - geom.con_a @ q) / norms, 1e-3)
            for i in np.nonzero(rho_c < rho0)[0]:
                force -= gain * (1.0 / rho_c[i] - 1.0 / rho0) / rho_c[i] ** 2 * geom.con_a[i] / norms[i]
        return force

    def state(self) -> list[np.ndarray]:
        return []


class NCbfFilter(QPFilter):
    """``n-cbf``: the barrier rows of the nominal model only."""

    name = "n-cbf"

    def __init__(self, spec: FollowerSpec, params: NCbfParams) -> None:
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers)

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        _, _, s, bt = self.nominal(q, dq, ob)
        assert self.qp is not None
        res = self.qp.solve(tau_bar, bt.g, bt.u - bt.f, -self.K * dq, lo=self.lo, hi=self.hi)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)


class RCbfFilter(QPFilter):
    """``r-cbf``: the condition for every parameter vector of a grid over the box (ref. [45])."""

    name = "r-cbf"

    def __init__(self, spec: FollowerSpec, params: RCbfParams) -> None:
        self.grid = parameter_grid(spec.theta_bounds, params.grid_points)
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers * len(self.grid))

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        minv, h, s, bt = self.nominal(q, dq, ob)
        G_rob, h_rob = robust_rows(self.model, q, dq, bt.c, bt.f, bt.u, minv, h, self.grid)
        assert self.qp is not None
        res = self.qp.solve(tau_bar, G_rob, h_rob, -self.K * dq, lo=self.lo, hi=self.hi)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)


class GpCbfFilter(QPFilter):
    """``gp-cbf``: Delta(tau) ~ c.(mu + J (tau - tau_prev)), N = beta |c| sigma (ref. [47])."""

    name = "gp-cbf"

    def __init__(self, spec: FollowerSpec, params: GpCbfParams) -> None:
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers)
        self.p = params
        self.gp = GPResidual(spec.model.dof, params.window, params.lengthscale, params.noise, params.beta)

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        if (bad := self.non_finite_state(q, dq, ob)) is not None:
            return bad
        minv, h, s, bt = self.nominal(q, dq, ob)
        self.gp.observe(q, dq, self.dt, self.model, self.theta_nom)
        mean, std, jac = self.gp.predict(np.concatenate([q, dq, tau_prev]), q.size)
        # the J part moves into the row's gradient
        g = bt.g + bt.c @ jac
        margin = bt.c @ (mean - jac @ tau_prev) + self.p.beta * np.sqrt(np.einsum("ij,ij->i", bt.c, bt.c)) * std
        assert self.qp is not None
        res = self.qp.solve(tau_bar, g, bt.u - bt.f - margin, -self.K * dq, lo=self.lo, hi=self.hi)
        self.gp.remember(q, dq, res.tau, minv @ (res.tau - h))
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)


#: the registry: scenario filter name -> (parameter struct, filter class)
FILTERS: dict[str, tuple[type, Callable[..., SafetyFilter]]] = {
    "ob-cbf": (ObCbfParams, ObCbfFilter),
    "n-cbf": (NCbfParams, NCbfFilter),
    "r-cbf": (RCbfParams, RCbfFilter),
    "gp-cbf": (GpCbfParams, GpCbfFilter),
    "apf": (ApfParams, ApfFilter),
    "none": (NoneParams, NoFilter),
}


def make_filter(spec: FollowerSpec) -> SafetyFilter:
    """The filter of ``spec.safety`` (a parameter struct); without barriers every variant is ``none``."""
    params = spec.safety
    if params.name not in FILTERS:
        raise ValueError(f"unknown filter {params.name!r}")
    struct, cls = FILTERS[params.name]
    if not isinstance(params, struct):
        raise TypeError(f"filter {params.name!r} needs {struct.__name__}, got {type(params).__name__}")
    if spec.geometry.n_barriers == 0:
        return NoFilter(spec, NoneParams())  # nothing to keep: every variant is the saturated nominal
    return cls(spec, params)
