"""Typed scenario files: the public TOML contract of corral.

A scenario is decoded by msgspec into frozen structs that forbid unknown keys,
then checked semantically (expressions parse, ids exist, Assumption 1 and 2 of
the paper hold).  Every failure raises :class:`ScenarioError` whose message is
one line naming the file and the key, e.g.::

    scenarios/bad.toml: delay_class[1].edges[0]: unknown agent id 99
"""

from __future__ import annotations

import itertools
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

FilterName = Literal["ob-cbf", "n-cbf", "r-cbf", "gp-cbf", "apf", "none"]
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


class Safety(_Base):
    filter: FilterName = "ob-cbf"
    barrier: BarrierName = "ecbf"
    xi: float = 0.1
    delta: float = 0.1
    iota: float = 30.0
    #: observer gain of (53); unset: 5 (the paper) with fixed margins, 1 / control_period_s with derived ones
    #: (the discrete observer is then deadbeat: its error is the last period's change of Delta, not a sum)
    k1: float | None = None
    #: ECBF gains: h'' + alpha1 h' + alpha0 h >= 0 (poles of s^2 + alpha1 s + alpha0, must be real)
    ecbf_alpha: list[float] = msgspec.field(default_factory=lambda: [2.0, 1.0])
    #: "derived": observer and sampling margins computed from the scenario (agent/safety/margins.py);
    #: "fixed": the paper's N(t) = eps0 e^{-k1 t} + l_delta / k1 with the two keys below
    margins: MarginsMode = "derived"
    #: Lipschitz (rate) bound l of Delta used in N(t) = eps0 e^{-k1 t} + l/k1 (54)-(55)
    l_delta: float = 1.0
    #: bound on the initial observer error |eps(0)|
    eps0: float = 10.0
    #: weight of the slack variable of the fallback QP
    slack_penalty: float = 1.0e6
    #: artificial potential field of ref. [36]: gain and influence range beyond the danger radius
    apf_gain: float = 50.0
    apf_range: float = 5.0
    #: GP-CBF: samples in the sliding window, kernel length scale, confidence multiplier
    gp_window: int = 60
    gp_lengthscale: float = 2.0
    gp_beta: float = 2.0
    gp_noise: float = 1.0e-2
    #: OB-CBF: bound the torque dependence of Delta (input sensitivity over param_bounds)
    input_robust: bool = False
    #: follower radius r: pairwise rows keep every two followers >= 2 r apart (0 = off)
    agent_radius: float = 0.0
    #: speed cap per component that makes the neighbours' motion bounded (0 = 4 x leaders' speed)
    speed_max: float = 0.0
    #: deadlock detection and resolution (a detour around the binding barrier)
    deadlock: bool = True
    #: moving obstacles' rows on the capsule they sweep over a short horizon (agent/safety/squeeze.py)
    squeeze: bool = True
    #: strips also between a moving obstacle and another obstacle (pockets; agent/safety/squeeze.py): opt-in,
    #: the 50-scenario campaign violated more with them on (docs/campaign.md)
    squeeze_obstacles: bool = False
    #: leave sideways before a moving obstacle closes the gap a follower is in (agent/safety/pinch.py)
    pinch: bool = True
    #: plan a way out of a pocket that moving obstacles will close, before it closes (agent/safety/haven.py)
    haven: bool = True
    #: backup-set rows: keep an escape open from pockets that moving obstacles close (agent/safety/backup.py)
    backup: bool = False
    #: derived margins at the follower's own speed (a table over speeds), not only at the leaders' speed
    speed_margins: bool = True
    #: shrink the parameter box with every measured period (set-membership; agent/safety/membership.py): the
    #: derived rows' model grid then spans only the parameters consistent with the plant's measurements
    set_membership: bool = True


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


def _min_inertia_det(kind: str, theta: tuple[float, ...]) -> float:
    """Smallest det M over configurations (planar2: a3 (a1 - a3) - a2^2 cos^2 q2; pointmass: m^2)."""
    if kind == "planar2":
        a1, a2, a3 = theta
        return a3 * (a1 - a3) - a2 * a2 if a3 > 0 else -1.0
    return theta[0] ** 2 if theta[0] > 0 else -1.0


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
        corners = itertools.product(*sc.model.param_bounds)
        bad = next((c for c in corners if _min_inertia_det(sc.model.kind, c) <= 0.0), None)
        if bad is not None:
            raise _fail(source, "model.param_bounds", f"the box contains {list(bad)}, whose inertia is not positive definite (Property 2)")
        for key in ("true_params", "nominal_params"):
            vals = getattr(sc.model, key)
            if not all(lo <= v <= hi for v, (lo, hi) in zip(vals, sc.model.param_bounds)):
                raise _fail(source, "model.param_bounds", f"does not contain model.{key} {vals}")
    c = sc.control
    for key in ("sigma", "lam", "K", "Xi", "tau_max"):
        _finite(source, f"control.{'lambda' if key == 'lam' else key}", getattr(c, key), positive=True)
    s = sc.safety
    for key in ("xi", "delta", "iota", "slack_penalty", "apf_gain", "apf_range", "gp_lengthscale"):
        _finite(source, f"safety.{key}", getattr(s, key), positive=True)
    if s.k1 is not None:
        _finite(source, "safety.k1", s.k1, positive=True)
        if s.k1 * r.control_period_s > 2.0:
            raise _fail(source, "safety.k1", f"k1 * control_period_s = {s.k1 * r.control_period_s:.3g} > 2: "
                        "the discretised observer (53) diverges")
    for key in ("l_delta", "eps0", "gp_beta", "gp_noise"):
        _finite(source, f"safety.{key}", getattr(s, key), nonneg=True)
    if len(s.ecbf_alpha) != 2 or not all(math.isfinite(a) and a > 0 for a in s.ecbf_alpha):
        raise _fail(source, "safety.ecbf_alpha", "must be two positive numbers [alpha1, alpha0]")
    if s.ecbf_alpha[0] * s.ecbf_alpha[0] < 4.0 * s.ecbf_alpha[1]:  # not ** 2: that raises OverflowError at 1e308
        raise _fail(source, "safety.ecbf_alpha", f"{s.ecbf_alpha} has complex poles (needs alpha1^2 >= 4 alpha0): "
                    "h'' + alpha1 h' + alpha0 h >= 0 would let h overshoot below 0")
    for key in ("agent_radius", "speed_max"):
        _finite(source, f"safety.{key}", getattr(s, key), nonneg=True)
    if s.gp_window < 2:
        raise _fail(source, "safety.gp_window", "must be >= 2")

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
        if s.agent_radius > 0:
            for k2, other in enumerate(sc.follower[:i]):
                gap = math.dist(fo.q0, other.q0)
                if gap < 2.0 * s.agent_radius:
                    raise _fail(source, f"{key}.q0", f"{gap:.4g} from follower {other.id} (follower[{k2}]), "
                                f"closer than 2 * safety.agent_radius = {2.0 * s.agent_radius:g}")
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


def loads_scenario(text: str | bytes, source: str = "<scenario>") -> Scenario:
    """Decode and validate a scenario from TOML text; ``source`` names it in the error messages
    (``<scenario>`` when not given)."""
    try:
        raw = tomllib.loads(text.decode() if isinstance(text, bytes) else text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(source, "", f"not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise _fail(source, "", "not UTF-8 text") from None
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
