"""The scenario certificate of the ``reference`` filter: valid, impossible or unknown, with the reason.

``valid`` means the run is safe by the argument of docs/safety.md, with no premise left unchecked:

(a) the tube certificate (:mod:`agent.safety.tube`) holds for every follower's parameter box:
    |q_i - r_i| <= rho for every true parameter in the box, zero-order hold and torque limit included;
(b) every follower's first plan, from rest at its start, verifies (:mod:`agent.safety.committed`):
    it keeps every barrier inflated by rho clear and ends at rest in a haven.
Then r_i is always on a verified plan (a candidate is committed only if it verifies), so every
clearance of q_i stays positive.

``impossible`` must follow from a bound that holds for every controller: a follower that starts in a
danger set, or whose reachable free space closes (:func:`agent.safety.reach.reachable_closure`, with
the speed bound every Euler-Lagrange plant of the box obeys under the torque limit).

``unknown`` is everything else (the tube cannot be certified, a start within rho of a barrier, no
verified first plan); the reason names it.  ``corral run`` refuses an uncertified scenario unless
``--uncertified`` is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import msgspec
import numpy as np

from agent.safety.committed import CommittedPlanner
from agent.safety.environment import Environment
from agent.safety.havens import HavenMap, build_haven_map
from agent.safety.plan import PlanParams, verify
from agent.safety.reach import closure_reason, start_in_danger
from agent.safety.tube import ReferenceLimits, TrackingGains, TubeCertificate, box_terms
from agent.safety.tube_pd import certify_tube_pd as certify_tube
from agent.safety.tube_pd import choose_gains_pd as choose_gains
from plant.models import ELModel, make_model
from plant.motion import obstacle_motion
from plant.params import nominal_parameters, parameter_box
from wire.scenario import Scenario

__all__ = ["FollowerStart", "ReferenceParts", "ScenarioCertificate", "reference_parts", "certify_scenario",
           "inverse_inertia_max"]

Verdict = Literal["valid", "impossible", "unknown"]

#: clearance kept beyond the tube radius (units): the verified plans keep the plant strictly outside
CLEARANCE = 1e-3

#: time step of the reachable-set check (s)
REACH_STEP_S = 1.0


@dataclass(frozen=True)
class FollowerStart:
    """One follower's first plan: whether it verifies, where it ends and from when that point is a haven."""

    follower: int
    ok: bool
    reason: str
    rest_point: tuple[float, ...] | None
    min_clearance: float | None


@dataclass(frozen=True)
class ReferenceParts:
    """What every follower of a scenario shares: the environment, the haven map, the plan parameters;
    and per follower: its box, the box centre, its gains and tube certificate."""

    env: Environment
    havens: HavenMap
    plan: PlanParams
    limits: ReferenceLimits
    boxes: tuple[np.ndarray, ...]
    centres: tuple[np.ndarray, ...]
    gains: tuple[TrackingGains, ...]
    tubes: tuple[TubeCertificate, ...]
    rho: float  # the largest certified radius over the followers (every barrier is inflated by it)
    box_source: str


@dataclass(frozen=True)
class ScenarioCertificate:
    verdict: Verdict
    reason: str
    rho: float
    box_source: str
    tubes: tuple[TubeCertificate, ...]
    starts: tuple[FollowerStart, ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        tube = self.tubes[0] if self.tubes else None
        return {
            "verdict": self.verdict, "reason": self.reason, "rho": self.rho, "box_source": self.box_source,
            "tube": None if tube is None else {k: getattr(tube, k) for k in tube.__dataclass_fields__},
            "starts": [s.__dict__ for s in self.starts], "notes": list(self.notes),
        }


def inverse_inertia_max(model: ELModel, box: np.ndarray) -> float:
    """sup lambda_max(M(q, theta)^-1) over the box and every configuration, exactly: 1 / the tube's
    inf lambda_min(M) (:func:`agent.safety.tube.box_terms`, extreme at the vertices and cos q2 = +-1);
    inf when the box holds an inertia that is not positive definite."""
    try:
        return 1.0 / box_terms(model, box, box.mean(axis=1)).m_lo
    except ValueError:
        return math.inf


def _box_source(sc: Scenario) -> str:
    if sc.model.param_bounds is not None:
        return "model.param_bounds"
    return "default box around each follower's nominal parameters (plant.params.parameter_box)"


#: reference_parts of the scenarios seen last (the check and the setup of one process share them)
_PARTS: dict[bytes, ReferenceParts] = {}


def reference_parts(sc: Scenario) -> ReferenceParts:
    """The shared parts of ``sc``'s reference filter (cached per scenario: setup and check share them)."""
    key = msgspec.json.encode(sc)
    parts = _PARTS.get(key)
    if parts is None:
        if len(_PARTS) >= 4:
            _PARTS.pop(next(iter(_PARTS)))
        parts = _PARTS[key] = _build_parts(sc)
    return parts


def _build_parts(sc: Scenario) -> ReferenceParts:
    model = make_model(sc.model.kind)
    T = sc.run.control_period_s
    conf = sc.safety
    limits = ReferenceLimits(v_max=conf.reference.v_max, a_max=conf.reference.a_max)
    thetas = nominal_parameters(sc)
    boxes, centres, gains, tubes = [], [], [], []
    done: dict[bytes, tuple[TrackingGains, TubeCertificate]] = {}  # one certificate per distinct box
    for theta0 in thetas:
        box = parameter_box(sc, theta0)
        centre = box.mean(axis=1)
        if box.tobytes() not in done:
            tr = conf.tracker
            if tr.k is None or tr.lam is None:
                g = choose_gains(model, box, T, limits, sc.control.tau_max)
                g = TrackingGains(k=tr.k if tr.k is not None else g.k, lam=tr.lam if tr.lam is not None else g.lam,
                                  Xi=sc.control.Xi)
            else:  # the file's gains: no search
                g = TrackingGains(k=tr.k, lam=tr.lam, Xi=sc.control.Xi)
            done[box.tobytes()] = (g, certify_tube(model, box, centre, g, limits, T, sc.control.tau_max))
        g, tube = done[box.tobytes()]
        boxes.append(box)
        centres.append(centre)
        gains.append(g)
        tubes.append(tube)
    rho = max((t.rho for t in tubes), default=0.0)
    if not math.isfinite(rho):
        # no certified tube: an uncertified run (--uncertified) inflates every barrier by the
        # scenario's stated fallback instead; the verdict says unknown either way
        rho = conf.reference.fallback_margin
    env = Environment.from_scenario(sc)
    step_ticks = max(1, round(conf.planner.step_s / T))
    replan_ticks = step_ticks * max(1, round(conf.planner.replan_s / (step_ticks * T)))
    # every barrier inflated by the tube radius and a small clearance the run keeps on top
    margin = rho + CLEARANCE
    plan = PlanParams(step_ticks=step_ticks, horizon=conf.planner.horizon, replan_ticks=replan_ticks,
                      v_max=limits.v_max, a_max=limits.a_max, margin=margin)
    # the haven map is built with the plan QP's own padding, (v_max + obstacle speed) h / 2 beyond the
    # margin: a plan resting in a haven then meets every row of the next QP, so the committed plan,
    # shifted, stays a feasible point and a follower never rests where no candidate can start
    h = step_ticks * T
    pad = (limits.v_max + float(env.speed.max(initial=0.0))) * h / 2.0
    havens = build_haven_map(env, margin=margin + pad)
    return ReferenceParts(env, havens, plan, limits, tuple(boxes), tuple(centres), tuple(gains), tuple(tubes),
                          rho, _box_source(sc))


def _impossible(sc: Scenario, minv_max: float) -> str | None:
    """A reason no controller can keep ``sc`` safe, from bounds that hold for every controller."""
    why = start_in_danger(sc)
    if why is not None or not math.isfinite(minv_max):
        return why
    # |dq| <= F minv_max t from rest whatever the controller (agent.safety.reach), F = sqrt(d) tau_max + G0
    g0 = 0.0
    if sc.model.kind == "pointmass" and sc.model.param_bounds is not None:
        g0 = math.hypot(*(max(abs(lo), abs(hi)) for lo, hi in sc.model.param_bounds[1:3]))
    elif sc.model.kind == "pointmass":
        return None  # the constant force is unbounded without a box: no speed bound, no claim
    accel_bound = (math.sqrt(2.0) * sc.control.tau_max + g0) * minv_max
    return closure_reason(sc, accel_bound, obstacle_motion(sc).speed, REACH_STEP_S)


def certify_scenario(sc: Scenario) -> ScenarioCertificate:
    """valid / impossible / unknown for the ``reference`` filter on ``sc``, with the reason."""
    model = make_model(sc.model.kind)
    parts = reference_parts(sc)
    minv_max = max(inverse_inertia_max(model, box) for box in parts.boxes)
    why = _impossible(sc, minv_max)
    if why is not None:
        return ScenarioCertificate("impossible", why, parts.rho, parts.box_source, parts.tubes, ())
    bad_tube = next(((i, t) for i, t in enumerate(parts.tubes) if not t.ok), None)
    if bad_tube is not None:
        i, t = bad_tube
        return ScenarioCertificate("unknown", f"follower {sc.follower[i].id}: tube not certified: {'; '.join(t.reasons)}",
                                   parts.rho, parts.box_source, parts.tubes, ())
    starts = []
    for fo in sc.follower:
        planner = CommittedPlanner(parts.env, parts.havens, parts.plan)
        ok, reason = planner.initial_plan(np.asarray(fo.q0, float), 0.0)
        plan = planner.plan
        rest = None if plan is None or not ok else tuple(float(x) for x in plan.sample(plan.t_end)[0])
        clearance = None
        if ok and plan is not None:
            _, clearance, _ = verify(plan, parts.env, parts.havens, parts.plan)
        starts.append(FollowerStart(fo.id, ok, reason, rest, clearance))
    bad = next((s for s in starts if not s.ok), None)
    if bad is not None:
        return ScenarioCertificate("unknown", f"follower {bad.follower}: no verified first plan: {bad.reason}",
                                   parts.rho, parts.box_source, parts.tubes, tuple(starts))
    return ScenarioCertificate("valid", f"tube rho = {parts.rho:.3g}, every start has a verified plan to a haven",
                               parts.rho, parts.box_source, parts.tubes, tuple(starts))
