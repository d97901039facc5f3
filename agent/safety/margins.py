"""Safety margins derived from what a scenario states, and the pre-run check.

Nothing here is tuned: every number follows from the parameter box, the nominal
parameters, ``tau_max``, the control period, the obstacles' paths, the delay
schedules and the ECBF gains (docs/safety.md, "Derived margins").  Three pieces:

* :class:`ModelBounds` -- sups over the parameter box and every configuration of
  the model error's ingredients (torque sensitivity ``W``, ``|E|``, ``|dE/dq|``,
  the Coriolis part, the inertia), computed on a grid.
* :func:`row_margins` -- the observer bound N and the jerk bound J of every row at
  the scenario's reference motion: what the default filter uses (agent/safety/obcbf.py).
* :func:`sampling_margin`, :func:`end_of_period_bound` -- the ZOH margin: the
  ECBF condition at the end of the period under the held torque.
* :func:`check_scenario` -- the margins at the scenario's reference motion, every
  passage (pair of barriers) that the inflated safe sets close, with place and
  time, and whether the scenario can be made safe at all.

Pure: no I/O, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant.models import ELModel
from plant.motion import MotionBounds, leader_accel, leader_speed
from plant.params import box_grid
from plant.sv2 import singular_values
from wire.scenario import Scenario

__all__ = [
    "ModelBounds", "model_bounds", "model_bounds_each",
    "RowMargins", "row_margins", "speed_table", "standoff", "end_of_period_bound",
    "state_rate", "sampling_margin", "Passage", "ScenarioCheck",
]

_Q_GRID = 73  # configurations q2 in [0, 2 pi) (planar2: M depends on q2 only)
_PARAM_POINTS = 5  # grid points per parameter axis of the box
_DIRS = 72  # unit directions for sups over |n| = 1 and |u| = 1
#: the speed ladder of the margins ends where a row's margin exceeds this share of a1 |dq|
DAMPING_SHARE = 0.1


# -- the model error's ingredients over the box ---------------------------------------
@dataclass(frozen=True)
class ModelBounds:
    """Sups over the parameter box, the nominal models and every configuration.

    With ``E = M^{-1} - Mbar^{-1}`` and ``b = M^{-1} h - Mbar^{-1} hbar`` (h = C dq + G)
    the model error of an ECBF row with unit normal ``n`` is ``Delta = -n.(E tau - b)``.

    Attributes
    ----------
    W : float
        sup |n^T E|_1: |Delta(tau) - Delta(tau')| <= W |tau - tau'|_inf.
    E2 : float
        sup ||E||_2.
    dE2 : float
        sup ||dE/dq||_2 per unit joint speed (planar2: d/dq2; pointmass: 0).
    B2 : float
        sup |b_C(u)| over |u| = 1 for the velocity-quadratic part: |b_C| <= B2 |dq|^2.
    dB3 : float
        sup of the configuration derivative of that part: |d b_C/dq . dq| <= dB3 |dq|^3.
    B0 : float
        sup |b_G|, the constant-force part (pointmass: |M^{-1} G - Mbar^{-1} Gbar|).
    minv_max : float
        sup ||M^{-1}||_2 over the box (true accelerations: |ddq| <= minv_max (|tau| + |h|)).
    minv_min : float
        inf of the smallest singular value of M^{-1} (the worst-case authority per unit torque).
    C2 : float
        sup |h_C(u)| over |u| = 1 for the true models: |C dq| <= C2 |dq|^2.
    G0 : float
        sup |G| over the box.
    """

    W: float
    E2: float
    dE2: float
    B2: float
    dB3: float
    B0: float
    minv_max: float
    minv_min: float
    C2: float
    G0: float


def model_bounds(model: ELModel, bounds: np.ndarray, nominals: np.ndarray) -> ModelBounds:
    """Grid sups of :class:`ModelBounds` over the box and every nominal vector in ``nominals``.

    ``bounds`` (p, 2) is the known box; ``nominals`` (m, p) the followers' nominal
    parameters (each follower's model of the CBF rows).  A grid sup is not a proof;
    the grid includes the box's vertices, where the extremes of M^{-1} lie for these
    models (M is affine in theta), and ``tests/test_margins.py`` checks the bounds
    against random samples off the grid.
    """
    each = model_bounds_each(model, bounds, nominals)
    return ModelBounds(**{f: (min if f == "minv_min" else max)(getattr(mb, f) for mb in each)
                          for f in ModelBounds.__dataclass_fields__})


def model_bounds_each(model: ELModel, bounds: np.ndarray, nominals: np.ndarray) -> list[ModelBounds]:
    """:func:`model_bounds` of each nominal vector of ``nominals`` (m, p) on its own, in one pass.

    The box's grid part (M^{-1}, G, C(q, u) u of every grid model at every configuration) is the
    same for every nominal model: one pass over the configurations serves every follower of a
    scenario (their nominal-dependent sups reduced per nominal), where one call per follower
    recomputed the grid part each time (most of the in-process run's start-up).  Element by
    element the same arithmetic as one call per nominal.
    """
    nominals = np.atleast_2d(np.asarray(nominals, float))
    m = nominals.shape[0]
    grid = box_grid(np.asarray(bounds, float), _PARAM_POINTS)
    angles = np.linspace(0.0, 2.0 * np.pi, _DIRS, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (K, 2)
    qs = np.linspace(0.0, 2.0 * np.pi, _Q_GRID, endpoint=False) if model.name == "planar2" else np.zeros(1)
    dq_eps = 1e-5
    C2 = G0 = 0.0
    minv_max, minv_min = 0.0, math.inf
    # the nominal-dependent sups, one entry per nominal
    W, E2, dE2, B2, dB3, B0 = (np.zeros(m) for _ in range(6))
    u1, u2 = dirs[:, 0], dirs[:, 1]

    def parts(q: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M^{-1} (n, 2, 2), G (n, 2), C(q, u) u over the directions (n, K, 2)) for the rows of ``thetas``.

        C(q, u) u is a quadratic form in u: three evaluations besides G give every direction exactly
        (was one evaluation per direction: 36 per configuration, most of a follower's start-up)."""
        minv, g = model.minv_h_many(q, zero, thetas)
        h11 = model.minv_h_many(q, e1, thetas)[1] - g
        h22 = model.minv_h_many(q, e2, thetas)[1] - g
        h12 = 0.5 * (model.minv_h_many(q, e12, thetas)[1] - g - h11 - h22)
        hc = ((u1 ** 2)[None, :, None] * h11[:, None] + (2 * u1 * u2)[None, :, None] * h12[:, None]
              + (u2 ** 2)[None, :, None] * h22[:, None])
        return minv, g, hc

    zero, e1, e2, e12 = np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0])
    for q2 in qs:
        q = np.array([0.0, q2])
        qp = np.array([0.0, q2 + dq_eps])
        minv_t, h0_t, hC_t = parts(q, grid)  # (G, 2, 2), (G, 2): G only, (G, K, 2): velocity-quadratic
        minv_tp, _, hC_tp = parts(qp, grid)
        sv = singular_values(minv_t)
        minv_max = max(minv_max, float(sv.max()))
        minv_min = min(minv_min, float(sv.min()))
        G0 = max(G0, float(np.linalg.norm(h0_t, axis=1).max()))
        C2 = max(C2, float(np.linalg.norm(hC_t, axis=2).max()))
        bC_t = hC_t @ minv_t.transpose(0, 2, 1)  # (G, K, 2): M^{-1} C(q, u) u
        bC_tp = hC_tp @ minv_tp.transpose(0, 2, 1)
        bG_t = np.einsum("gde,ge->gd", minv_t, h0_t)
        # every nominal model at once: (m, ...) stacks, each sup reduced per nominal
        mn, g0n, hCn = parts(q, nominals)
        mnp, _, hCnp = parts(qp, nominals)
        E = minv_t[None] - mn[:, None]  # (m, G, 2, 2)
        Ep = minv_tp[None] - mnp[:, None]
        W = np.maximum(W, np.abs(np.einsum("kd,mgde->mgke", dirs, E)).sum(axis=3).max(axis=(1, 2)))
        E2 = np.maximum(E2, singular_values(E).max(axis=(1, 2)))
        dE2 = np.maximum(dE2, singular_values((Ep - E) / dq_eps).max(axis=(1, 2)))
        bC = bC_t[None] - (hCn @ mn.transpose(0, 2, 1))[:, None]  # (m, G, K, 2)
        bCp = bC_tp[None] - (hCnp @ mnp.transpose(0, 2, 1))[:, None]
        B2 = np.maximum(B2, np.linalg.norm(bC, axis=3).max(axis=(1, 2)))
        dB3 = np.maximum(dB3, np.linalg.norm((bCp - bC) / dq_eps, axis=3).max(axis=(1, 2)))
        B0 = np.maximum(B0, np.linalg.norm(bG_t[None] - np.einsum("mde,me->md", mn, g0n)[:, None], axis=2).max(axis=1))
    if model.name != "planar2":
        dE2 = dB3 = np.zeros(m)  # M, C independent of q
    return [ModelBounds(W=float(W[i]), E2=float(E2[i]), dE2=float(dE2[i]), B2=float(B2[i]), dB3=float(dB3[i]),
                        B0=float(B0[i]), minv_max=minv_max, minv_min=minv_min, C2=C2, G0=G0) for i in range(m)]


# -- the online bounds the controller uses ---------------------------------------------
def state_rate(mb: ModelBounds, speed: float, tau_norm: float, accel: float, turn_rate: np.ndarray) -> np.ndarray:
    """L: |d/dt Delta| at fixed torque, per row (``turn_rate`` = |dn/dt| of the row's normal)."""
    return (turn_rate * (mb.E2 * tau_norm + mb.B2 * speed * speed + mb.B0)
            + mb.dE2 * speed * tau_norm + mb.dB3 * speed ** 3 + 2.0 * mb.B2 * speed * accel)


def sampling_margin(
    dt: float,
    alpha1: float,
    alpha0: float,
    rel_speed: np.ndarray,
    dist: np.ndarray,
    accel: float,
    jerk_q: float,
    ob_accel: np.ndarray,
    ob_jerk: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(nu, J): the ZOH margin of the ECBF condition per row, and the bound J >= |h'''|.

    Between samples the condition value ``c(t) = h'' + alpha1 h' + alpha0 h`` changes at
    most at ``|c'| <= J + alpha1 |h''| + alpha0 |h'|``; requiring ``c(t_k) >= nu`` with
    ``nu = T sup|c'|`` keeps ``c(t) >= 0`` on the whole period (Breeden, Garg, Panagou
    2022, Lipschitz form, evaluated on the one-step reachable speeds).  For an obstacle
    row (``dist`` finite) with relative speed w and ``rho = |w| / dist``::

        |h'|  <= |w|,   |h''| <= |w| rho + A + a_ob,
        |h'''| <= 3 rho (|w| rho + A + a_ob) + jerk_q + j_ob        (n' = O(rho))

    and for a half-plane (``dist = inf``) the curvature terms vanish.
    """
    rho = np.where(np.isfinite(dist), rel_speed / np.maximum(dist, 1e-9), 0.0)
    acc_h = rel_speed * rho + accel + ob_accel
    jerk = 3.0 * rho * acc_h + jerk_q + ob_jerk
    nu = dt * (jerk + alpha1 * acc_h + alpha0 * rel_speed)
    return nu, jerk


# -- the margins at the reference motion (what the filter uses and the check prints) -------------
@dataclass(frozen=True)
class RowMargins:
    """Per barrier row: the observer bound N and the jerk bound J at the reference motion."""

    N: np.ndarray
    J: np.ndarray
    speed: float  # reference speed of a follower (the leaders' largest speed)
    accel: float  # reference acceleration bound (leaders' + what one torque change can add)
    tau_norm: float  # reference torque norm (to move the heaviest model of the box at that acceleration)
    dtau: float  # reference torque change per period


def row_margins(mb: ModelBounds, sc: Scenario, mo: MotionBounds, speed: float | None = None) -> RowMargins:
    """N and J per barrier row for a follower moving with the leaders (docs/safety.md).

    Reference motion: speed ``v`` = the leaders' largest speed, torque change per period
    ``K sigma v T`` (a neighbour sample shifts (7) by sigma times the neighbour's
    displacement, (11) multiplies by K), acceleration = the leaders' largest plus
    ``minv_max`` times that change, torque = what the heaviest model of the box needs for
    it.  With the deadbeat observer (k1 T = 1) the observer's error is one period's change
    of Delta at fixed torque plus the ZOH residual: ``N = T L + T J / 2``.
    """
    T = sc.run.control_period_s
    v_ref = leader_speed(sc)
    # the torque change and the acceleration are those of the reference motion; a follower
    # faster than the leaders (``speed``) changes the kinematic and velocity terms only
    v = v_ref if speed is None else max(float(speed), v_ref)
    a_lead = leader_accel(sc)
    dtau = sc.control.K * sc.control.sigma * v_ref * T
    acc = a_lead + mb.minv_max * dtau
    tau = acc / max(mb.minv_min, 1e-12) + mb.C2 * v * v + mb.G0
    nc = len(sc.constraint)
    radii = np.array([ob.radius for ob in sc.obstacle] + [math.inf] * nc)
    rel = v + np.concatenate([mo.speed, np.zeros(nc)]) + T * acc
    speed_T = v + T * acc
    jerk_q = mb.dE2 * speed_T * tau + mb.dB3 * speed_T ** 3 + 2.0 * mb.B2 * speed_T * acc
    a1, a0 = sc.safety.ecbf_alpha
    _, J = sampling_margin(T, a1, a0, rel, radii, acc, jerk_q, np.concatenate([mo.accel, np.zeros(nc)]),
                           np.concatenate([mo.jerk, np.zeros(nc)]))
    turn = np.where(np.isfinite(radii), rel / np.where(np.isfinite(radii), radii, 1.0), 0.0)
    N = T * state_rate(mb, speed_T, tau, acc, turn) + 0.5 * T * J
    return RowMargins(N=N, J=J, speed=v, accel=acc, tau_norm=tau, dtau=dtau)


def speed_table(mb: ModelBounds, sc: Scenario, mo: MotionBounds, v_top: float = 50.0, ratio: float = 1.1
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speeds, N, J): the row margins at follower speeds from the reference speed up to ``v_top``.

    The speeds are the reference speed and a geometric ladder (factor ``ratio``) above it;
    a follower at speed |dq| uses the first row whose speed is >= |dq| (so its margins are
    those of a speed at least its own, up to the top, where the ladder ends: the first speed
    at which a row's margin exceeds ``DAMPING_SHARE a1 v``; above it the top row is used).
    """
    v_ref = leader_speed(sc)
    v0 = max(v_ref, 0.05)
    n = int(math.ceil(math.log(max(v_top / v0, 1.0)) / math.log(ratio))) + 1
    speeds = np.concatenate([[v_ref], v0 * ratio ** np.arange(n)])
    speeds = speeds[np.concatenate([[True], speeds[1:] > v_ref])]
    rows = [row_margins(mb, sc, mo, float(v)) for v in speeds]
    N, J = np.stack([r.N for r in rows]), np.stack([r.J for r in rows])
    # the ladder ends where the margin stops being small against the ECBF's damping a1 v: beyond it a
    # margin that grows with the speed would push the follower (and its speed) further -- the speed
    # feeds itself (docs/safety.md, "Margins at the follower's speed")
    T = sc.run.control_period_s
    a1, a0 = sc.safety.ecbf_alpha
    c_h = 1.0 + a1 * T + 0.5 * a0 * T * T
    c_j = T + 0.5 * a1 * T * T + a0 * T ** 3 / 6.0
    m = (N * c_h + J * c_j).max(axis=1) if N.shape[1] else np.zeros(speeds.size)
    ok = m <= DAMPING_SHARE * a1 * speeds
    ok[0] = True
    top = int(np.argmin(ok)) if not ok.all() else speeds.size
    return speeds[:top], N[:top], J[:top]


def end_of_period_bound(hd: np.ndarray, h: np.ndarray, alpha1: float, alpha0: float, T: float, J: np.ndarray
                        ) -> np.ndarray:
    """u_T: the bound on -h'' that keeps the ECBF condition at the end of the period.

    Taylor with remainder under the held torque, J bounding the third derivative of h:
    -h'' (1 + a1 T + a0 T^2/2) <= (a1 + a0 T) h' + a0 h - J (T + a1 T^2/2 + a0 T^3/6).
    """
    c_h = 1.0 + alpha1 * T + 0.5 * alpha0 * T * T
    c_j = T + 0.5 * alpha1 * T * T + alpha0 * T ** 3 / 6.0
    return ((alpha1 + alpha0 * T) * hd + alpha0 * h - J * c_j) / c_h


def standoff(rm: RowMargins, T: float, alpha1: float, alpha0: float) -> np.ndarray:
    """Where the derived rows hold a follower at rest: h = margin / alpha0 per row.

    The row bound is min(u, u_T) - N; at rest u_T = (a0 h - J c_J) / c_H, so the ECBF
    holds h >= (N c_H + J c_J) / a0.
    """
    c_h = 1.0 + alpha1 * T + 0.5 * alpha0 * T * T
    c_j = T + 0.5 * alpha1 * T * T + alpha0 * T ** 3 / 6.0
    return (rm.N * c_h + rm.J * c_j) / alpha0


# -- the pre-run check -----------------------------------------------------------------
@dataclass(frozen=True)
class Passage:
    """A gap between two barriers that the inflated safe sets close."""

    where: str  # e.g. "ob3 / c2 (q1 + q2 <= 184)"
    t_s: float | None  # time of the narrowest gap (None: static)
    gap: float  # narrowest free distance between the two danger sets
    needed: float  # what the inflated sets need: the two standoffs


@dataclass(frozen=True)
class ScenarioCheck:
    margins: dict[str, float]
    passages: list[Passage]
    impossible: bool
    reason: str
    notes: list[str] = field(default_factory=list)
