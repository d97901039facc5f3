"""The shared pieces of the safety filter variants (agent/safety/filters.py, agent/safety/obcbf.py).

Barrier and QP parameters, the filter interface, the barrier rows and the common
part of the QP variants (nominal model, rows, the QP, the brake).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from plant.barriers import BarrierTerms, Geometry, PlanarECBF, barrier_terms, distance_terms, safety_terms
from plant.qp import SafetyQP

if TYPE_CHECKING:
    from agent.spec import FollowerSpec, ObstacleState

__all__ = ["BarrierParams", "QPParams", "FilterOutput", "SafetyFilter", "BarrierRows", "QPFilter", "clip_box",
           "clip_or_brake"]


@dataclass(frozen=True)
class BarrierParams:
    """Which barrier the rows use and its constants: paper (39)-(40) or the ECBF."""

    kind: str  # "ecbf" | "paper"
    alpha1: float
    alpha0: float
    xi: float
    delta: float
    iota: float
    #: ECBF rows outside the inner set ask for the kinematic bound (plant.barriers): ob-cbf's, not the baselines'
    recover: bool = False


@dataclass(frozen=True)
class QPParams:
    slack_penalty: float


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
            return self.planar.terms(q, dq, ob.p, ob.v, ob.a, minv, h, bp.alpha1, bp.alpha0, bp.recover)
        if bp.kind == "ecbf":
            # the ECBF works on the clearances h; the paper's s_k follow from them exactly:
            # s = h (h + 2r) for obstacles, s = h |a| for half-planes
            hval, sd, alpha, beta = distance_terms(q, dq, ob.p, ob.v, ob.a, geom)
            no = geom.n_obstacles
            s = np.concatenate([hval[:no] * (hval[:no] + 2.0 * geom.radii), hval[no:] * self.con_norms])
            bt = barrier_terms(bp.kind, hval, sd, alpha, beta, minv, h, bp.xi, bp.delta, bp.iota, bp.alpha1, bp.alpha0,
                              bp.recover)
            return s, bt
        s, sd, alpha, beta = safety_terms(q, dq, ob.p, ob.v, ob.a, geom)
        return s, barrier_terms(bp.kind, s, sd, alpha, beta, minv, h, bp.xi, bp.delta, bp.iota, bp.alpha1, bp.alpha0,
                              bp.recover)


def clip_box(tau: np.ndarray, tau_max: float) -> np.ndarray:
    return np.minimum(np.maximum(tau, -tau_max), tau_max)


def clip_or_brake(tau: np.ndarray, dq: np.ndarray, K: float, tau_max: float, mode: str) -> tuple[np.ndarray, str]:
    """``tau`` saturated, or -- when it is not finite -- the brake ``-K dq`` saturated (mode ``brake``).

    The filters without a QP (``none``, ``apf``) take the QP's last resort (plant.qp) for a
    non-finite torque, so a NaN never reaches the actuator and the step counts as a fallback;
    a non-finite ``dq`` brakes with 0 in its place.
    """
    # one cheap test on the hot path; the exact one only when the sum of squares is not finite
    if math.isfinite(float(tau @ tau)) or np.isfinite(tau).all():
        return clip_box(tau, tau_max), mode
    return clip_box(np.nan_to_num(-K * np.asarray(dq, dtype=float), nan=0.0), tau_max), "brake"


class QPFilter:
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

    def non_finite_state(self, q: np.ndarray, dq: np.ndarray, ob: ObstacleState) -> FilterOutput | None:
        """The brake (a counted fallback, as the QP's last resort) when q or dq is not finite, else None.

        A non-finite state has no barrier rows to evaluate (``cos(inf)`` raises) and would
        feed NaN into the observer; the QP checks the torque and bounds itself (plant.qp).
        """
        if math.isfinite(float(q @ q + dq @ dq)) or (np.isfinite(q).all() and np.isfinite(dq).all()):
            return None
        s = safety_terms(q, dq, ob.p, ob.v, ob.a, self.spec.geometry)[0]
        return FilterOutput(clip_box(np.nan_to_num(-self.K * dq, nan=0.0), self.spec.gains.tau_max), "brake", 0, s)

    def state(self) -> list[np.ndarray]:
        return []


