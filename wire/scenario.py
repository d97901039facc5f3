"""Typed scenario files: the public TOML contract of corral.

A scenario is decoded by msgspec into frozen structs that forbid unknown keys,
then checked semantically (expressions parse, ids exist, Assumption 1 and 2 of
the paper hold).  Every failure raises :class:`ScenarioError` whose message is
one line naming the file and the key, e.g.::

    scenarios/bad.toml: delay_class[1].edges[0]: unknown agent id 99
"""

from __future__ import annotations

import logging
import math
import re
import tomllib
from collections import deque
from pathlib import Path
from typing import Literal, get_args

import msgspec
import numpy as np

from .bounds import rate_bound
from .expr import Expr, ExprError
from .interval import eval_interval, sup_bound
from .param_box import default_box, first_singular_corner, nominal_spread

__all__ = [
    "ScenarioError",
    "Scenario",
    "Run",
    "Model",
    "Control",
    "Safety",
    "Leader",
    "Follower",
    "DelayClass",
    "Obstacle",
    "Constraint",
    "load_scenario",
    "loads_scenario",
    "MODEL_DOF",
    "MODEL_NPARAM",
    "FILTER_NAMES",
    "BARRIER_NAMES",
]

FilterName = Literal["reference", "ob-cbf", "n-cbf", "r-cbf", "gp-cbf", "apf", "none"]
BarrierName = Literal["paper", "ecbf"]
MarginsMode = Literal["derived", "fixed"]
ModelKind = Literal["planar2", "pointmass"]
#: the filter and barrier names a scenario may give (the one list: the CLIs, the registry of
#: agent.safety.filters and the report's labels follow it)
FILTER_NAMES: tuple[str, ...] = get_args(FilterName)
BARRIER_NAMES: tuple[str, ...] = get_args(BarrierName)

#: longest run and most control ticks a scenario may ask for (116 days; 1e9 ticks)
MAX_DURATION_S = 1e7
MAX_TICKS = 1e9
#: largest magnitude of a scenario number (gains, constants, radii, states): squares and cubes of
#: it stay far inside float64 in the margins (1e308 would overflow ``corral check``)
MAX_MAGNITUDE = 1e12
#: degrees of freedom and parameter count of each model kind
MODEL_DOF = {"planar2": 2, "pointmass": 2}
MODEL_NPARAM = {"planar2": 3, "pointmass": 3}


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line: ``file: key: reason``."""


class _Base(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class Run(_Base):
    duration_s: float
    control_period_s: float
    plant_substeps: int = 4
    seed: int = 0


class Model(_Base):
    kind: ModelKind
    true_params: list[float]
    nominal_params: list[float]
    #: half-width of the uniform noise added to each nominal parameter per follower
    nominal_noise: float = 0.0
    #: [lo, hi] per parameter: the known bounds used by the projection of (12) and by R-CBF
    param_bounds: list[list[float]] | None = None


class Control(_Base):
    sigma: float
    lam: float = msgspec.field(name="lambda")
    K: float
    Xi: float
    #: actuator limit per torque component (box constraint in the QP, saturation otherwise)
    tau_max: float = 200.0


class ReferenceConf(_Base):
    """``[safety.reference]``: the bounds of every follower's reference r_i (a double integrator)."""

    #: sup |r'| (units/s): how fast a follower may go; the tube radius grows with it
    v_max: float = 1.0
    #: sup |r''| (units/s^2)
    a_max: float = 1.0
    #: inflation of every barrier (units) when the tube cannot be certified: only an uncertified
    #: run (`corral run --uncertified`) uses it, and it carries no guarantee
    fallback_margin: float = 0.5


class PlannerConf(_Base):
    """``[safety.planner]``: the committed plan of the reference (agent/safety/committed.py)."""

    #: spacing of the plan's knots (s), rounded to whole control periods
    step_s: float = 0.1
    #: knots per plan (the plan covers horizon * step_s seconds and ends at rest in a haven)
    horizon: int = 20
    #: how often a new plan is tried (s), rounded to whole knots
    replan_s: float = 0.1


class TrackerConf(_Base):
    """``[safety.tracker]``: the law (11)-(12) that tracks the reference (agent/law/tracking.py).
    Unset gains are chosen from the parameter box (agent.safety.tube.choose_gains)."""

    #: inertia-weighted feedback gain k (1/s): tau = Y theta_hat - k M(q, theta_c) s
    k: float | None = None
    #: Lambda (1/s) of the sliding variable s = dq - r' + Lambda (q - r)
    lam: float | None = None


class Safety(_Base):
    #: "reference": safety on a certified reference with committed plans (the default); the others
    #: are the paper's filter and its baselines on the torque (docs/safety.md)
    filter: FilterName = "reference"
    reference: ReferenceConf = msgspec.field(default_factory=ReferenceConf)
    planner: PlannerConf = msgspec.field(default_factory=PlannerConf)
    tracker: TrackerConf = msgspec.field(default_factory=TrackerConf)
    barrier: BarrierName = "ecbf"
    xi: float = 0.1
    delta: float = 0.1
    iota: float = 30.0
    #: ECBF gains: h'' + alpha1 h' + alpha0 h >= 0 (poles of s^2 + alpha1 s + alpha0, must be real)
    ecbf_alpha: list[float] = msgspec.field(default_factory=lambda: [2.0, 1.0])
    #: weight of the slack variable of the torque filters' fallback QP (plant/qp.py: the hard QP (56)
    #: can be infeasible; the slack QP then relaxes every barrier row by one slack >= 0)
    slack_penalty: float = 1.0e6
    #: artificial potential field of ref. [36]: gain and influence range beyond the danger radius
    apf_gain: float = 50.0
    apf_range: float = 5.0
    #: GP-CBF: samples in the sliding window, kernel length scale, confidence multiplier
    gp_window: int = 60
    gp_lengthscale: float = 2.0
    gp_beta: float = 2.0
    gp_noise: float = 1.0e-2
    #: ``[safety.obcbf]``: the paper's filter (``filter = "ob-cbf"``) and its margins
    obcbf: ObCbfConf = msgspec.field(default_factory=lambda: ObCbfConf())


class ObCbfConf(_Base):
    """``[safety.obcbf]``: the observer (53) and the margins of the paper's filter (agent/safety/obcbf.py).

    The barrier keys of ``[safety]`` (barrier, xi, delta, iota, ecbf_alpha, slack_penalty) are shared
    by every torque-level filter (ob-cbf, n-cbf, r-cbf, gp-cbf); the ``apf_`` and ``gp_`` keys belong to
    apf and gp-cbf.  These keys also load from ``[safety]`` itself (the layout of earlier files).
    """

    #: observer gain of (53); unset: 5 (the paper) with fixed margins, 1 / control_period_s with derived ones
    #: (the discrete observer is then deadbeat: its error is the last period's change of Delta, not a sum)
    k1: float | None = None
    #: "derived": observer and sampling margins computed from the scenario (agent/safety/margins.py);
    #: "fixed": the paper's N(t) = eps0 e^{-k1 t} + l_delta / k1 with the two keys below
    margins: MarginsMode = "derived"
    #: Lipschitz (rate) bound l of Delta used in N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55)
    l_delta: float = 1.0
    #: bound on the initial observer error |eps(0)|
    eps0: float = 10.0
    #: bound the torque dependence of Delta (input sensitivity over the box; fixed margins only)
    input_robust: bool = False
    #: derived margins at the follower's own speed (a table over speeds), not only at the leaders' speed
    speed_margins: bool = True
    #: shrink the parameter box with every measured period (set-membership; agent/safety/membership.py): the
    #: derived rows' model grid then spans only the parameters consistent with the plant's measurements
    set_membership: bool = True


#: ``[safety]`` keys of earlier files that now live in ``[safety.obcbf]`` (moved on load)
OBCBF_KEYS = ("k1", "margins", "l_delta", "eps0", "input_robust", "speed_margins", "set_membership")
#: ``[safety]`` keys of mechanisms the torque filters no longer have (the reference filter subsumes them)
REMOVED_SAFETY_KEYS = ("squeeze", "squeeze_obstacles", "pinch", "haven", "backup", "deadlock", "agent_radius",
                       "speed_max")


class Leader(_Base):
    id: int
    position: list[str]


class Follower(_Base):
    id: int
    q0: list[float]
    dq0: list[float] | None = None


class DelayClass(_Base):
    edges: list[list[int]]
    delay_s: str
    #: the bounded smooth noise delta(t) in [0, noise_s] added to the schedule
    noise_s: float = 0.0
    #: largest angular frequency (rad/s) of the noise; |d delta/dt| <= noise_s * noise_rate
    noise_rate: float = 0.5
    name: str = ""


class Obstacle(_Base):
    id: int
    position: list[str]
    radius: float
    name: str = ""


class Constraint(_Base):
    a: list[float]
    b: float
    name: str = ""

    def unit(self) -> tuple[list[float], float]:
        """The same half-plane ``a . q <= b`` with a unit normal: ``(a / |a|, b / |a|)``.

        ``b / |a|`` is the origin's signed clearance; validation keeps ``a`` nonzero.
        """
        n = math.hypot(*self.a)
        return [x / n for x in self.a], self.b / n


class Scenario(_Base, kw_only=True):
    run: Run
    model: Model
    control: Control
    safety: Safety = msgspec.field(default_factory=Safety)
    leader: list[Leader]
    follower: list[Follower]
    delay_class: list[DelayClass]
    obstacle: list[Obstacle] = msgspec.field(default_factory=list)
    constraint: list[Constraint] = msgspec.field(default_factory=list)
    name: str = ""

    @property
    def dof(self) -> int:
        return MODEL_DOF[self.model.kind]

    @property
    def follower_ids(self) -> list[int]:
        return [f.id for f in self.follower]

    @property
    def leader_ids(self) -> list[int]:
        return [ld.id for ld in self.leader]


_LOC = re.compile(r" - at `\$(.*)`$")

#: warnings of a scenario that loads (a delay clipped at 0 over part of the run, true parameters
#: outside the default box): logged, never raised
log = logging.getLogger("wire.scenario")


def _loc_from_msgspec(message: str) -> tuple[str, str]:
    match = _LOC.search(message)
    if not match:
        return "", message
    loc = match.group(1).lstrip(".")
    return loc, message[: match.start()]


def _fail(source: str, key: str, reason: str) -> ScenarioError:
    return ScenarioError(f"{source}: {key}: {reason}" if key else f"{source}: {reason}")


def _finite(source: str, key: str, value: float, positive: bool = False, nonneg: bool = False) -> None:
    if not math.isfinite(value):
        raise _fail(source, key, f"must be finite, got {value}")
    if abs(value) > MAX_MAGNITUDE:
        raise _fail(source, key, f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {value:g}")
    if positive and value <= 0:
        raise _fail(source, key, f"must be > 0, got {value}")
    if nonneg and value < 0:
        raise _fail(source, key, f"must be >= 0, got {value}")


def _finite_path(source: str, key: str, expr: Expr, duration_s: float) -> None:
    """A path must stay a float64 number, with its velocity and acceleration, over the whole run
    (checked on the grid on which :func:`wire.bounds.rate_bound` checks Assumption 2: 0.05 s apart,
    4000 points at most); the message names the first time of the grid where it is not."""
    ts = np.linspace(0.0, duration_s, max(2, min(4000, int(duration_s / 0.05) + 1)))
    jets = expr.jet_array(ts)
    bad = ~np.isfinite(jets).all(axis=0)
    if bad.any():
        raise _fail(source, key, f"{expr.text!r} is not finite at t = {ts[np.argmax(bad)]:g} (overflow)")


def _expr(source: str, key: str, text: str) -> Expr:
    try:
        return Expr(text)
    except ExprError as exc:
        raise _fail(source, key, f"bad expression {text!r}: {exc}") from None


def _validate(sc: Scenario, source: str) -> None:
    r = sc.run
    _finite(source, "run.duration_s", r.duration_s, positive=True)
    _finite(source, "run.control_period_s", r.control_period_s, positive=True)
    if r.plant_substeps < 1:
        raise _fail(source, "run.plant_substeps", "must be >= 1")
    if r.control_period_s > r.duration_s:
        raise _fail(source, "run.control_period_s", "longer than run.duration_s")
    # grids and tick counts are int(duration / step): bound them (1e308 s would overflow the
    # loader's own grids, OverflowError; 1e-300 s periods make a run that never ends)
    if r.duration_s > MAX_DURATION_S:
        raise _fail(source, "run.duration_s", f"{r.duration_s:g} s is longer than {MAX_DURATION_S:g} s")
    if r.duration_s / r.control_period_s > MAX_TICKS:
        raise _fail(source, "run.control_period_s", f"{r.duration_s / r.control_period_s:.3g} ticks, more than {MAX_TICKS:g}")
    npar = MODEL_NPARAM[sc.model.kind]
    d = sc.dof
    for key in ("true_params", "nominal_params"):
        vals = getattr(sc.model, key)
        if len(vals) != npar:
            raise _fail(source, f"model.{key}", f"{sc.model.kind} needs {npar} parameters, got {len(vals)}")
        for i, v in enumerate(vals):
            _finite(source, f"model.{key}[{i}]", v)
    _finite(source, "model.nominal_noise", sc.model.nominal_noise, nonneg=True)
    if sc.model.param_bounds is not None:
        if len(sc.model.param_bounds) != npar:
            raise _fail(source, "model.param_bounds", f"needs {npar} [lo, hi] pairs")
        for i, pair in enumerate(sc.model.param_bounds):
            if len(pair) != 2 or not all(math.isfinite(x) for x in pair) or pair[0] > pair[1]:
                raise _fail(source, f"model.param_bounds[{i}]", "must be [lo, hi] with lo <= hi")
        bad = first_singular_corner(sc.model.kind, sc.model.param_bounds)
        if bad is not None:
            raise _fail(source, "model.param_bounds", f"the box contains {list(bad)}, whose inertia is not positive definite (Property 2)")
        for key in ("true_params", "nominal_params"):
            vals = getattr(sc.model, key)
            if not all(lo <= v <= hi for v, (lo, hi) in zip(vals, sc.model.param_bounds)):
                raise _fail(source, "model.param_bounds", f"does not contain model.{key} {vals}")
    else:
        _check_default_box(sc, source)
    c = sc.control
    for key in ("sigma", "lam", "K", "Xi", "tau_max"):
        _finite(source, f"control.{'lambda' if key == 'lam' else key}", getattr(c, key), positive=True)
    s = sc.safety
    for key in ("xi", "delta", "iota", "slack_penalty", "apf_gain", "apf_range", "gp_lengthscale"):
        _finite(source, f"safety.{key}", getattr(s, key), positive=True)
    ob = s.obcbf
    if ob.k1 is not None:
        _finite(source, "safety.obcbf.k1", ob.k1, positive=True)
        if ob.k1 * r.control_period_s > 2.0:
            raise _fail(source, "safety.obcbf.k1", f"k1 * control_period_s = {ob.k1 * r.control_period_s:.3g} > 2: "
                        "the discretised observer (53) diverges")
    for key in ("l_delta", "eps0"):
        _finite(source, f"safety.obcbf.{key}", getattr(ob, key), nonneg=True)
    for key in ("gp_beta", "gp_noise"):
        _finite(source, f"safety.{key}", getattr(s, key), nonneg=True)
    if len(s.ecbf_alpha) != 2 or not all(math.isfinite(a) and a > 0 for a in s.ecbf_alpha):
        raise _fail(source, "safety.ecbf_alpha", "must be two positive numbers [alpha1, alpha0]")
    if s.ecbf_alpha[0] * s.ecbf_alpha[0] < 4.0 * s.ecbf_alpha[1]:  # not ** 2: that raises OverflowError at 1e308
        raise _fail(source, "safety.ecbf_alpha", f"{s.ecbf_alpha} has complex poles (needs alpha1^2 >= 4 alpha0): "
                    "h'' + alpha1 h' + alpha0 h >= 0 would let h overshoot below 0")
    if s.gp_window < 2:
        raise _fail(source, "safety.gp_window", "must be >= 2")
    _finite(source, "safety.reference.v_max", s.reference.v_max, positive=True)
    _finite(source, "safety.reference.a_max", s.reference.a_max, positive=True)
    _finite(source, "safety.reference.fallback_margin", s.reference.fallback_margin, nonneg=True)
    _finite(source, "safety.planner.step_s", s.planner.step_s, positive=True)
    _finite(source, "safety.planner.replan_s", s.planner.replan_s, positive=True)
    if s.planner.horizon < 2:
        raise _fail(source, "safety.planner.horizon", "must be >= 2 knots")
    for key in ("k", "lam"):
        if getattr(s.tracker, key) is not None:
            _finite(source, f"safety.tracker.{key}", getattr(s.tracker, key), positive=True)

    ids: dict[int, str] = {}
    for i, ld in enumerate(sc.leader):
        key = f"leader[{i}]"
        if ld.id in ids:
            raise _fail(source, f"{key}.id", f"duplicate agent id {ld.id}")
        ids[ld.id] = "leader"
        if len(ld.position) != d:
            raise _fail(source, f"{key}.position", f"needs {d} expressions, got {len(ld.position)}")
        for j, text in enumerate(ld.position):
            _finite_path(source, f"{key}.position[{j}]", _expr(source, f"{key}.position[{j}]", text), sc.run.duration_s)
    for i, fo in enumerate(sc.follower):
        key = f"follower[{i}]"
        if fo.id in ids:
            raise _fail(source, f"{key}.id", f"duplicate agent id {fo.id}")
        ids[fo.id] = "follower"
        if len(fo.q0) != d:
            raise _fail(source, f"{key}.q0", f"needs {d} numbers, got {len(fo.q0)}")
        for j, v in enumerate(fo.q0):
            _finite(source, f"{key}.q0[{j}]", v)
        if fo.dq0 is not None:
            if len(fo.dq0) != d:
                raise _fail(source, f"{key}.dq0", f"needs {d} numbers, got {len(fo.dq0)}")
            for j, v in enumerate(fo.dq0):
                _finite(source, f"{key}.dq0[{j}]", v)
    if not sc.leader:
        raise _fail(source, "leader", "at least one leader is required")
    if not sc.follower:
        raise _fail(source, "follower", "at least one follower is required")

    seen: dict[tuple[int, int], int] = {}
    for ci, dc in enumerate(sc.delay_class):
        key = f"delay_class[{ci}]"
        _expr(source, f"{key}.delay_s", dc.delay_s)
        _finite(source, f"{key}.noise_s", dc.noise_s, nonneg=True)
        _finite(source, f"{key}.noise_rate", dc.noise_rate, nonneg=True)
        if not dc.edges:
            raise _fail(source, f"{key}.edges", "a delay class needs at least one edge")
        for ei, edge in enumerate(dc.edges):
            ekey = f"{key}.edges[{ei}]"
            if len(edge) != 2:
                raise _fail(source, ekey, "an edge is [from, to]")
            src, dst = edge
            for agent in edge:
                if agent not in ids:
                    raise _fail(source, ekey, f"unknown agent id {agent}")
            if src == dst:
                raise _fail(source, ekey, "self-loop")
            if ids[dst] == "leader":
                raise _fail(source, ekey, f"leader {dst} cannot receive: virtual leaders have no in-edges (L_A, eq. 3)")
            if (src, dst) in seen:
                raise _fail(source, ekey, f"edge {src}->{dst} already in delay_class[{seen[(src, dst)]}]")
            seen[(src, dst)] = ci
    # Assumption 1: every follower is reachable from at least one leader
    out: dict[int, list[int]] = {}
    for src, dst in seen:
        out.setdefault(src, []).append(dst)
    reached = set(sc.leader_ids)
    queue = deque(sc.leader_ids)
    while queue:
        node = queue.popleft()
        for nxt in out.get(node, []):
            if nxt not in reached:
                reached.add(nxt)
                queue.append(nxt)
    for i, fo in enumerate(sc.follower):
        if fo.id not in reached:
            raise _fail(source, f"follower[{i}]", f"follower {fo.id} has no path from any leader (Assumption 1)")
    # Assumption 2: |dT/dt| <= gamma <= 1 (checked on a dense grid of the schedule plus noise bound)

    for ci, dc in enumerate(sc.delay_class):
        try:
            gamma = rate_bound(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.duration_s)
        except ExprError as exc:
            raise _fail(source, f"delay_class[{ci}].delay_s", str(exc)) from None
        if not math.isfinite(gamma) or gamma >= 1.0:
            raise _fail(
                source,
                f"delay_class[{ci}].delay_s",
                f"|dT/dt| reaches {gamma:.3g} >= 1, which breaks Assumption 2 (messages would overtake each other)",
            )
    for ci, dc in enumerate(sc.delay_class):
        _check_delay_sign(source, f"delay_class[{ci}].delay_s", Expr(dc.delay_s), dc.noise_s, sc.run.duration_s)
    for i, ob in enumerate(sc.obstacle):
        key = f"obstacle[{i}]"
        if len(ob.position) != d:
            raise _fail(source, f"{key}.position", f"needs {d} expressions, got {len(ob.position)}")
        for j, text in enumerate(ob.position):
            _finite_path(source, f"{key}.position[{j}]", _expr(source, f"{key}.position[{j}]", text), sc.run.duration_s)
        _finite(source, f"{key}.radius", ob.radius, positive=True)
    for i, con in enumerate(sc.constraint):
        key = f"constraint[{i}]"
        if len(con.a) != d:
            raise _fail(source, f"{key}.a", f"needs {d} numbers, got {len(con.a)}")
        if not all(math.isfinite(x) for x in con.a) or not any(con.a):
            raise _fail(source, f"{key}.a", "must be finite and not all zero")
        _finite(source, f"{key}.b", con.b)


def _check_default_box(sc: Scenario, source: str) -> None:
    """Property 2 without ``model.param_bounds``: the plant's and every follower's nominal inertia
    positive definite (the default box, :func:`wire.param_box.default_box`, is built around them)."""
    m = sc.model
    where = " (at q2 = 0)" if m.kind == "planar2" else ""
    if first_singular_corner(m.kind, [[v, v] for v in m.true_params]) is not None:
        raise _fail(source, "model.true_params", f"{list(m.true_params)} has an inertia that is not positive "
                    f"definite{where} (Property 2)")
    bad = first_singular_corner(m.kind, nominal_spread(m.nominal_params, m.nominal_noise))
    if bad is not None:
        spread = f" +- nominal_noise {m.nominal_noise:g}" if m.nominal_noise > 0 else ""
        raise _fail(source, "model.nominal_params", f"{list(m.nominal_params)}{spread} reaches the corner "
                    f"{[float(x) for x in bad]}, whose inertia is not positive definite{where} (Property 2)")
    box = default_box(m.kind, m.nominal_params, m.nominal_noise)
    if not all(lo <= v <= hi for v, (lo, hi) in zip(m.true_params, box)):
        log.warning("%s: model.true_params %s lie outside the default parameter box %s (no model.param_bounds): "
                    "the adaptive law's projection cannot reach them", source, list(m.true_params),
                    [[round(float(lo), 6), round(float(hi), 6)] for lo, hi in box])


def _check_delay_sign(source: str, key: str, expr: Expr, noise_s: float, duration_s: float) -> None:
    """A delay T(t) = expression + noise in [0, noise_s] is clipped at 0 where it is negative.

    Never positive over the run (and negative somewhere): a load error, the schedule says nothing.
    Negative over part of the run: a logged warning with the share of the run's time, measured on
    a grid of 0.01 s (at most 100001 points).  "Never positive" is confirmed by interval
    arithmetic (:func:`wire.interval.sup_bound`), so a grid that misses a short positive bump
    cannot refuse a good schedule.
    """
    ts = np.linspace(0.0, duration_s, max(2, min(100_001, int(duration_s / 0.01) + 1)))
    vals = expr.jet_array(ts)[0]
    lo_share = float(np.mean(vals + noise_s < 0.0))  # clipped whatever the noise
    hi_share = float(np.mean(vals < 0.0))  # clipped where the noise is 0
    if hi_share == 0.0:
        return
    if float(vals.max()) + noise_s <= 0.0:
        node = expr.ast
        upper, _ = sup_bound(lambda t: eval_interval(node, t)[0], expr, 0.0, duration_s, tol=1e-9)
        if upper + noise_s <= 1e-9:
            raise _fail(source, key, f"{expr.text!r} plus its noise (<= {noise_s:g} s) is never positive over "
                        f"the run's {duration_s:g} s: every message would be clipped to 0 delay")
    if noise_s == 0.0 or lo_share == hi_share:
        share = f"{100.0 * hi_share:.1f} % of the run's time"
    else:
        share = f"{100.0 * lo_share:.1f} % to {100.0 * hi_share:.1f} % of the run's time (with its noise in [0, {noise_s:g}] s)"
    log.warning("%s: %s: %r is negative over %s: the delay is clipped at 0 there", source, key, expr.text, share)


def upgrade_layout(raw: dict, source: str = "<scenario>", drop_removed: bool = False) -> None:
    """Move the OB-CBF keys an earlier file sets in ``[safety]`` into ``[safety.obcbf]`` (in place).

    A key of a removed mechanism is an error that says so (not a generic unknown key), or with
    ``drop_removed`` is dropped: a recorded scenario (every field written out) of an earlier run.
    """
    safety = raw.get("safety")
    if not isinstance(safety, dict):
        return
    for key in REMOVED_SAFETY_KEYS:
        if key in safety and drop_removed:
            del safety[key]
        elif key in safety:
            raise _fail(source, f"safety.{key}", "removed: the torque filters no longer have the squeeze strips, "
                        "pinch escape, haven search, deadlock detour, backup or pair rows (the reference filter "
                        "plans around obstacles); delete the key")
    flat = [key for key in OBCBF_KEYS if key in safety]
    if not flat:
        return
    table = safety.get("obcbf", {})
    if not isinstance(table, dict):
        return  # msgspec names the wrong type
    for key in flat:
        if key in table:
            raise _fail(source, f"safety.{key}", "set both in [safety] and in [safety.obcbf]")
    safety["obcbf"] = {**table, **{key: safety.pop(key) for key in flat}}


def loads_scenario(text: str | bytes, source: str = "<scenario>") -> Scenario:
    """Decode and validate a scenario from TOML text; ``source`` names it in the error messages
    (``<scenario>`` when not given)."""
    try:
        raw = tomllib.loads(text.decode() if isinstance(text, bytes) else text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(source, "", f"not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise _fail(source, "", "not UTF-8 text") from None
    upgrade_layout(raw, source)
    try:
        sc = msgspec.convert(raw, Scenario, strict=True)
    except msgspec.ValidationError as exc:
        loc, msg = _loc_from_msgspec(str(exc))
        if "Object contains unknown field" in msg:
            field = msg.split("`")[1] if "`" in msg else "?"
            loc = f"{loc}.{field}" if loc else field
            msg = "unknown key"
        elif "missing required field" in msg:
            field = msg.split("`")[1] if "`" in msg else "?"
            loc = f"{loc}.{field}" if loc else field
            msg = "missing required key"
        # msgspec names a field by its key in the file (`lambda`, not the attribute `lam`); a
        # rename here turned an unknown key `lam` into "control.lambda: unknown key"
        raise _fail(source, loc, msg) from None
    _validate(sc, source)
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read, decode and validate the scenario file at ``path``."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror}") from None
    return loads_scenario(data, str(p))
