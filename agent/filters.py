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
(``agent.qp.SafetyQP``) and the barrier rows (:class:`BarrierRows`) are shared.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Protocol

import numpy as np

from .barriers import BarrierTerms, Geometry, PlanarECBF, barrier_terms, distance_terms, safety_terms
from .qp import SafetyQP
from .uncertainty import DisturbanceObserver, GPResidual, input_sensitivity, parameter_grid, robust_rows

if TYPE_CHECKING:
    from .controller import FollowerSpec, ObstacleState

__all__ = [
    "BarrierParams", "QPParams", "ObCbfParams", "NCbfParams", "RCbfParams", "GpCbfParams", "ApfParams", "NoneParams",
    "FilterParams", "FilterOutput", "SafetyFilter", "BarrierRows", "FILTERS", "make_filter", "params_from_safety",
]


# -- parameters, one struct per variant ---------------------------------------------------
@dataclass(frozen=True)
class BarrierParams:
    """Which barrier the rows use and its constants: paper (39)-(40) or the ECBF."""

    kind: str  # "ecbf" | "paper"
    alpha1: float
    alpha0: float
    xi: float
    delta: float
    iota: float


@dataclass(frozen=True)
class QPParams:
    slack_penalty: float


@dataclass(frozen=True)
class ObCbfParams:
    barrier: BarrierParams
    qp: QPParams
    k1: float
    l_delta: float
    eps0: float
    input_robust: bool = False
    name: str = "ob-cbf"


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
        return ObCbfParams(bp, qp, k1=s.k1, l_delta=s.l_delta, eps0=s.eps0, input_robust=s.input_robust)  # type: ignore[attr-defined]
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


# -- the interface --------------------------------------------------------------------------
@dataclass
class FilterOutput:
    tau: np.ndarray
    mode: str  # nominal | qp | slack | brake | apf | none
    qp_ns: int  # the solver's own run time (PIQP info.run_time), 0 without a solve
    s: np.ndarray  # the paper's s_k at this state


class SafetyFilter(Protocol):
    name: str
    qp: SafetyQP | None

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput: ...

    def state(self) -> list[np.ndarray]: ...


class BarrierRows:
    """The rows psi' = f + g tau + Delta <= u of every barrier (nominal model), and s_k.

    Uses the fused d = 2 ECBF kernel when it applies (same numbers, 7x faster).
    """

    def __init__(self, geom: Geometry, bp: BarrierParams, dof: int) -> None:
        self.geom, self.bp = geom, bp
        self.planar = PlanarECBF(geom) if dof == 2 and bp.kind == "ecbf" and geom.n_barriers else None
        self.con_norms = np.sqrt((geom.con_a ** 2).sum(axis=1))

    def terms(self, q: np.ndarray, dq: np.ndarray, ob: ObstacleState, minv: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, BarrierTerms]:
        bp, geom = self.bp, self.geom
        if self.planar is not None:
            return self.planar.terms(q, dq, ob.p, ob.v, ob.a, minv, h, bp.alpha1, bp.alpha0)
        if bp.kind == "ecbf":
            # the ECBF works on the clearances h; the paper's s_k follow from them exactly:
            # s = h (h + 2r) for obstacles, s = h |a| for half-planes
            hval, sd, alpha, beta = distance_terms(q, dq, ob.p, ob.v, ob.a, geom)
            no = geom.n_obstacles
            s = np.concatenate([hval[:no] * (hval[:no] + 2.0 * geom.radii), hval[no:] * self.con_norms])
            bt = barrier_terms(bp.kind, hval, sd, alpha, beta, minv, h, bp.xi, bp.delta, bp.iota, bp.alpha1, bp.alpha0)
            return s, bt
        s, sd, alpha, beta = safety_terms(q, dq, ob.p, ob.v, ob.a, geom)
        return s, barrier_terms(bp.kind, s, sd, alpha, beta, minv, h, bp.xi, bp.delta, bp.iota, bp.alpha1, bp.alpha0)


def _clip(tau: np.ndarray, tau_max: float) -> np.ndarray:
    return np.minimum(np.maximum(tau, -tau_max), tau_max)


# -- the variants -----------------------------------------------------------------------------
class NoFilter:
    """``none``: the nominal torque, saturated at the actuator limit."""

    name = "none"
    qp = None

    def __init__(self, spec: FollowerSpec, params: NoneParams) -> None:
        self.geom, self.tau_max = spec.geometry, spec.gains.tau_max

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        s = safety_terms(q, dq, ob.p, ob.v, ob.a, self.geom)[0]
        return FilterOutput(_clip(tau_bar, self.tau_max), "none", 0, s)

    def state(self) -> list[np.ndarray]:
        return []


class ApfFilter:
    """``apf``: the repulsive force of an artificial potential field (ref. [36]) added to tau_bar.

    U = eta/2 (1/rho - 1/rho0)^2 for clearance rho < rho0 (rho0 = apf_range),
    rho = |q - p| - r for obstacles and the distance to the half-plane for
    constraints; the force -dU/dq is added to the nominal law.
    """

    name = "apf"
    qp = None

    def __init__(self, spec: FollowerSpec, params: ApfParams) -> None:
        self.p, self.geom, self.tau_max, self.d = params, spec.geometry, spec.gains.tau_max, spec.model.dof

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        s = safety_terms(q, dq, ob.p, ob.v, ob.a, self.geom)[0]
        return FilterOutput(_clip(tau_bar + self._force(q, ob), self.tau_max), "apf", 0, s)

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


class _QPFilter:
    """Shared part of the QP variants: nominal model, barrier rows, the QP, the brake."""

    name = ""

    def __init__(self, spec: FollowerSpec, bp: BarrierParams, qpp: QPParams, n_rows: int, sensitivity: bool = False) -> None:
        self.spec = spec
        self.model = spec.model
        self.theta_nom = np.array(spec.theta0, dtype=float)
        self.K = spec.gains.K
        self.dt = spec.dt
        self.nb = spec.geometry.n_barriers
        self.rows = BarrierRows(spec.geometry, bp, spec.model.dof)
        self.qp: SafetyQP | None = SafetyQP(spec.model.dof, n_rows, spec.gains.tau_max, qpp.slack_penalty, sensitivity)
        self.lo = -spec.gains.tau_max * np.ones(spec.model.dof)
        self.hi = spec.gains.tau_max * np.ones(spec.model.dof)

    def nominal(self, q: np.ndarray, dq: np.ndarray, ob: ObstacleState) -> tuple[np.ndarray, np.ndarray, np.ndarray, BarrierTerms]:
        minv, h = self.model.minv_h(q, dq, self.theta_nom)
        s, bt = self.rows.terms(q, dq, ob, minv, h)
        return minv, h, s, bt

    def state(self) -> list[np.ndarray]:
        return []


class NCbfFilter(_QPFilter):
    """``n-cbf``: the barrier rows of the nominal model only."""

    name = "n-cbf"

    def __init__(self, spec: FollowerSpec, params: NCbfParams) -> None:
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers)

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        _, _, s, bt = self.nominal(q, dq, ob)
        assert self.qp is not None
        res = self.qp.solve(tau_bar, bt.g, bt.u - bt.f, -self.K * dq, lo=self.lo, hi=self.hi)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)


class ObCbfFilter(_QPFilter):
    """``ob-cbf``: the observer (53) estimates Delta per row; the margin is N(t) (54)-(55)."""

    name = "ob-cbf"

    def __init__(self, spec: FollowerSpec, params: ObCbfParams) -> None:
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers, params.input_robust)
        self.p = params
        self.observer = DisturbanceObserver(self.nb, params.k1, params.eps0, params.l_delta)
        self.grid = parameter_grid(spec.theta_bounds) if params.input_robust else None

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        minv, _, s, bt = self.nominal(q, dq, ob)
        delta_hat, n_t = self.observer.estimate(bt.psi, t)
        h_rows = bt.u - bt.f - (delta_hat + n_t)
        assert self.qp is not None
        if self.grid is not None:
            W = input_sensitivity(self.model, q, dq, bt.c, minv, self.grid)
            res = self.qp.solve(tau_bar, bt.g, h_rows, -self.K * dq, W, tau_prev, self.lo, self.hi)
        else:
            res = self.qp.solve(tau_bar, bt.g, h_rows, -self.K * dq, lo=self.lo, hi=self.hi)
        self.observer.update(bt.f, bt.g, res.tau, delta_hat, self.dt)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)

    def state(self) -> list[np.ndarray]:
        return [self.observer.eta]


class RCbfFilter(_QPFilter):
    """``r-cbf``: the condition for every parameter vector of a grid over the box (ref. [45])."""

    name = "r-cbf"

    def __init__(self, spec: FollowerSpec, params: RCbfParams) -> None:
        self.grid = parameter_grid(spec.theta_bounds, params.grid_points)
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers * len(self.grid))

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
        minv, h, s, bt = self.nominal(q, dq, ob)
        G_rob, h_rob = robust_rows(self.model, q, dq, bt.c, bt.f, bt.u, minv, h, self.grid)
        assert self.qp is not None
        res = self.qp.solve(tau_bar, G_rob, h_rob, -self.K * dq, lo=self.lo, hi=self.hi)
        return FilterOutput(res.tau, res.mode, res.solve_ns, s)


class GpCbfFilter(_QPFilter):
    """``gp-cbf``: Delta(tau) ~ c.(mu + J (tau - tau_prev)), N = beta |c| sigma (ref. [47])."""

    name = "gp-cbf"

    def __init__(self, spec: FollowerSpec, params: GpCbfParams) -> None:
        super().__init__(spec, params.barrier, params.qp, spec.geometry.n_barriers)
        self.p = params
        self.gp = GPResidual(spec.model.dof, params.window, params.lengthscale, params.noise, params.beta)

    def apply(self, t: float, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob: ObstacleState,
              tau_prev: np.ndarray) -> FilterOutput:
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
