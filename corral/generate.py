"""Seeded random scenarios that exercise the safety filter: ``corral generate``.

:func:`generate` draws one scenario from a seed and returns it as a list of
:class:`Block` (a TOML table with the comments that say what it is for);
:func:`to_dict` and :func:`to_toml` turn the blocks into the decoded scenario
and into its file text, so ``tomllib.loads(to_toml(b)) == to_dict(b)``.  The
draws use :class:`random.Random` seeded with a string, whose stream is stable
across Python versions, so a seed names the same file everywhere.

What a scenario contains (the ranges are the module constants below):

* a model (``planar2`` or ``pointmass``) with a known parameter box, the true
  parameters drawn up to the box's edges and the nominal ones inside it;
* 3-5 virtual leaders in a fixed polygon whose centre moves on a line or an arc
  (bounded velocity and acceleration: Assumption 1's smooth leader paths);
* 3-12 followers started inside the constraints, outside the danger circles
  and pairwise apart, near the initial hull;
* obstacles timed to meet the hull during the run: static ones on the path,
  moving ones crossing it, and, against a half-plane parallel to the path, a
  static *gap* (danger circle a little off the wall) and a moving *squeeze*
  (an obstacle that sweeps in toward the wall and out again);
* 3-8 delay classes of the forms of Section V (constants, ``b + a sin(w t)``,
  ``b + a cos(w t)``, ``b + a |sin(w t)|``, ``b + a sin(w1 t) + c cos(w2 t)``)
  with ``|dT/dt| <= 0.6``, some up to 0.9 (near Assumption 2's limit of 1), and every
  follower reached from a leader (Assumption 1).

What users write, drawn from a second stream (``corral-generate-edges``, so the first
stream draws what it always drew): control periods 0.01-0.05 s, up to 20 followers,
some moving obstacles 2-5 times faster than the swarm, and the optional keys
``model.param_bounds``, ``control.tau_max`` and ``delay_class.noise_s`` left out now and
then (:data:`corral.generate_parts.OPTIONAL_ABSENT`).

The safety margins are not set: the scenario uses the filter's defaults, which
is what a user writing a new scenario gets.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field

from .generate_parts import delay_blocks, draw_graph, draw_model
from .scenario_toml import Block, to_dict, to_toml
from .scenario_toml import linear_expr as _lin
from .scenario_toml import rnd as _r

__all__ = ["Block", "generate", "to_dict", "to_toml", "generate_toml", "MODELS", "FOLLOWERS", "DELAY_CLASSES"]

MODELS = ("planar2", "pointmass")
FOLLOWERS = (3, 12)
#: the followers of the larger swarms (drawn from the second stream)
FOLLOWERS_MANY = (13, 20)
#: control periods: 0.01-0.05 s in steps of 5 ms
PERIODS = tuple(round(0.01 + 0.005 * i, 3) for i in range(9))
#: speed of the fast moving obstacles, relative to the swarm's
FAST_OBSTACLE = (2.0, 5.0)
LEADERS = (3, 5)
DELAY_CLASSES = (3, 8)
#: smallest centre distance between two followers at the start
START_SEPARATION = 1.5
#: smallest clearance of a start position to a danger circle or a half-plane
START_CLEARANCE = 1.5
_ATTEMPTS = 50


Vec = tuple[float, float]


# ----------------------------------------------------------------------------- paths


@dataclass(frozen=True)
class _Path:
    """The leaders' centre c(t): a line (curv = 0) or an arc of radius 1/|curv|."""

    c0: Vec
    heading: float
    speed: float
    curv: float

    def at(self, t: float) -> Vec:
        x0, y0 = self.c0
        if self.curv == 0.0:
            return (x0 + self.speed * t * math.cos(self.heading), y0 + self.speed * t * math.sin(self.heading))
        rad, th0, om = self._arc()
        cx, cy = x0 - rad * math.cos(th0), y0 - rad * math.sin(th0)
        return (cx + rad * math.cos(th0 + om * t), cy + rad * math.sin(th0 + om * t))

    def tangent(self, t: float) -> Vec:
        a = self.heading + self.speed * self.curv * t
        return (math.cos(a), math.sin(a))

    def _arc(self) -> tuple[float, float, float]:
        rad = 1.0 / abs(self.curv)
        # centre on the left of the heading for curv > 0 (counter-clockwise turn)
        th0 = self.heading - math.copysign(math.pi / 2, self.curv)
        return rad, th0, self.speed * self.curv

    def expr(self, offset: Vec) -> list[str]:
        """Expressions of c(t) + offset."""
        x0, y0 = self.c0[0] + offset[0], self.c0[1] + offset[1]
        if self.curv == 0.0:
            return [_lin(x0, [(self.speed * math.cos(self.heading), "t")]), _lin(y0, [(self.speed * math.sin(self.heading), "t")])]
        rad, th0, om = self._arc()
        cx, cy = x0 - rad * math.cos(th0), y0 - rad * math.sin(th0)
        arg = f"({_r(th0, 5)!r} + {_r(om, 6)!r}*t)" if om > 0 else f"({_r(th0, 5)!r} - {_r(-om, 6)!r}*t)"
        return [_lin(cx, [(rad, f"cos{arg}")]), _lin(cy, [(rad, f"sin{arg}")])]


def _normal(v: Vec) -> Vec:
    return (-v[1], v[0])


def _add(p: Vec, *terms: tuple[float, Vec]) -> Vec:
    x, y = p
    for s, v in terms:
        x, y = x + s * v[0], y + s * v[1]
    return (x, y)


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1]


# ----------------------------------------------------------------------------- scene


@dataclass
class _World:
    """What the start positions must avoid: obstacle centres at t = 0 and half-planes."""

    discs: list[tuple[Vec, float]] = field(default_factory=list)
    planes: list[tuple[Vec, float]] = field(default_factory=list)

    def clear(self, p: Vec) -> bool:
        ok_d = all(math.dist(p, c) - r >= START_CLEARANCE for c, r in self.discs)
        ok_p = all((b - _dot(a, p)) / math.hypot(*a) >= START_CLEARANCE for a, b in self.planes)
        return ok_d and ok_p


def _obstacle(i: int, name: str, pos: list[str], radius: float, comment: str) -> Block:
    return Block("obstacle", {"id": i, "name": name, "position": pos, "radius": _r(radius, 3)}, [comment], array=True)


def _moving(p: Vec, v: Vec, acc: Vec, te: float) -> list[str]:
    """p + v (t - te) + acc (t - te)^2 / 2 as expressions in t."""
    out = []
    for j in range(2):
        c0 = p[j] - v[j] * te + 0.5 * acc[j] * te * te
        c1 = v[j] - acc[j] * te
        out.append(_lin(c0, [(c1, "t"), (0.5 * acc[j], "t**2")]))
    return out


def _scene(rng: random.Random, path: _Path, radius: float, duration: float, world: _World,
           edge: random.Random | None = None) -> tuple[list[Block], list[Block]]:
    """Half-planes and obstacles timed to meet the hull during the run."""
    obstacles: list[Block] = []
    constraints: list[Block] = []
    ids = itertools.count(1)

    def window() -> float:
        return rng.uniform(0.3, 0.85) * duration

    def at_t0(expr_pos: Vec, r: float) -> None:
        world.discs.append((expr_pos, r))

    walls: list[tuple[Vec, float, float]] = []  # (unit normal, b, time at which it is nearest)
    n_walls = rng.choice([1, 1, 2]) if path.curv == 0.0 else 1
    for k in range(n_walls):
        tw = rng.uniform(0.35, 0.7) * duration
        nrm = _normal(path.tangent(tw))
        if path.curv != 0.0:  # the outer side of the arc, so the centre path stays inside
            side = -math.copysign(1.0, path.curv)
        elif k == 0:
            side = 1.0 if rng.random() < 0.5 else -1.0
        else:  # the opposite side: a corridor
            side = -walls[0][2]
        n = (side * nrm[0], side * nrm[1])
        off = rng.uniform(0.5, 1.1) * radius
        b = _dot(n, path.at(tw)) + off
        a = [_r(n[0]), _r(n[1])]
        walls.append((n, b, side))
        world.planes.append(((a[0], a[1]), _r(b)))
        constraints.append(Block("constraint", {"name": f"wall{k + 1}", "a": a, "b": _r(b)},
                                 [f"half-plane a . q <= b parallel to the path, {off:.1f} from the leaders' centre at t = {tw:.0f} s"
                                  + (" (the hull sticks out: followers are squeezed against it)" if off < radius else "")], array=True))

    for _ in range(rng.randint(1, 2)):  # static obstacles on the path
        te = window()
        r = rng.uniform(1.0, 0.4 * radius)
        p = _add(path.at(te), (rng.uniform(-0.6, 0.6) * radius, _normal(path.tangent(te))))
        at_t0(p, r)
        i = next(ids)
        obstacles.append(_obstacle(i, f"rock{i}", [repr(_r(p[0])), repr(_r(p[1]))], r,
                                   f"static obstacle on the path: the hull's centre passes it near t = {te:.0f} s"))
    for _ in range(rng.randint(1, 3)):  # moving obstacles crossing the path
        te = window()
        r = rng.uniform(1.0, 0.35 * radius)
        tan = path.tangent(te)
        p = _add(path.at(te), (rng.uniform(-0.5, 0.5) * radius, _normal(tan)))
        ang = math.pi if rng.random() < 0.2 else rng.choice([-1.0, 1.0]) * rng.uniform(math.pi / 4, 3 * math.pi / 4)
        speed = rng.uniform(0.05, 0.4)
        if edge is not None and edge.random() < 0.4:  # 2-5 times faster than the swarm
            speed = path.speed * edge.uniform(*FAST_OBSTACLE)
        dirn = (tan[0] * math.cos(ang) - tan[1] * math.sin(ang), tan[0] * math.sin(ang) + tan[1] * math.cos(ang))
        v = (speed * dirn[0], speed * dirn[1])
        acc = (0.0, 0.0)
        if rng.random() < 0.5:  # a bending track: constant acceleration across the velocity
            amag = rng.uniform(-1.0, 1.0) * min(0.004, 0.15 / max(te, duration - te))  # the speed grows by <= 0.15
            acc = (amag * -dirn[1], amag * dirn[0])
        at_t0(_add(p, (-te, v), (0.5 * te * te, acc)), r)
        i = next(ids)
        obstacles.append(_obstacle(i, f"mover{i}", _moving(p, v, acc, te), r,
                                   f"moving obstacle crossing the path at {speed:.2f} units/s, through the hull near t = {te:.0f} s"
                                   + (" (head-on)" if ang == math.pi else "")))
    for n, b, _side in walls:
        tan = (n[1], -n[0])
        if rng.random() < 0.7:  # a gap between a static obstacle and the wall
            te = window() if path.curv == 0.0 else rng.uniform(0.35, 0.7) * duration
            r = rng.uniform(1.5, 0.4 * radius)
            gap = rng.uniform(0.3, 3.0)
            c = path.at(te)
            foot = _add(c, (b - _dot(n, c), n))
            p = _add(foot, (-(r + gap), n))
            at_t0(p, r)
            i = next(ids)
            obstacles.append(_obstacle(i, f"gap{i}", [repr(_r(p[0])), repr(_r(p[1]))], r,
                                       f"static obstacle {gap:.2f} off the wall: a gap the followers near the wall must pass near t = {te:.0f} s"))
        if rng.random() < 0.6:  # a squeeze: an obstacle sweeps in toward the wall and out again
            te = rng.uniform(0.35, 0.8) * duration
            r = rng.uniform(1.5, 0.35 * radius)
            gap = rng.uniform(0.3, 3.0)
            c = path.at(te)
            foot = _add(c, (b - _dot(n, c), n))
            along = rng.uniform(-0.2, 0.2)
            half = rng.uniform(25.0, 50.0)  # s from farthest to nearest: d(t) = r + gap + A (1 - cos(pi (t - te) / half))
            w = math.pi / half
            amp = min(rng.uniform(0.5, 1.0) * radius, 0.35 / w)  # peak speed toward the wall A w <= 0.35
            centre = _add(foot, (-(r + gap + amp), n), (-along * te, tan))
            pos = [_lin(centre[j], [(along * tan[j], "t"), (n[j] * amp, f"cos({_r(w, 5)!r}*t - {_r(w * te, 5)!r})")]) for j in range(2)]
            at_t0(_add(foot, (-(r + gap + amp * (1 - math.cos(w * te))), n), (-along * te, tan)), r)
            i = next(ids)
            obstacles.append(_obstacle(i, f"squeeze{i}", pos, r,
                                       f"squeeze: sweeps in toward the wall and out again, nearest ({gap:.2f} off it) at t = {te:.0f} s and every {2 * half:.0f} s"))
    return obstacles, constraints


def _starts(rng: random.Random, centre: Vec, radius: float, n: int, world: _World) -> list[Vec] | None:
    """n start positions near the initial hull, clear of obstacles and walls and pairwise apart."""
    out: list[Vec] = []
    for _ in range(n):
        for tries in range(4000):
            spread = radius * (0.8 + tries / 1000.0)
            rho, ang = spread * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
            p = (_r(centre[0] + rho * math.cos(ang), 3), _r(centre[1] + rho * math.sin(ang), 3))
            if world.clear(p) and all(math.dist(p, o) >= START_SEPARATION for o in out):
                out.append(p)
                break
        else:
            return None
    return out


def generate(seed: int, duration_s: float = 120.0, followers: int | None = None) -> list[Block]:
    """Draw the scenario of ``seed`` for a run of ``duration_s`` (obstacle encounters fall inside it).

    ``followers`` fixes the number of followers (scale tests: 50 followers, one process each);
    otherwise it is drawn from :data:`FOLLOWERS`.  Every other draw is the same either way.
    """
    if followers is not None and followers < 1:
        raise ValueError(f"followers must be >= 1, got {followers}")
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    for attempt in range(_ATTEMPTS):
        rng = random.Random(f"corral-generate:{int(seed)}:{attempt}")
        edge = random.Random(f"corral-generate-edges:{int(seed)}:{attempt}")
        blocks = _draw(rng, int(seed), float(duration_s), followers, edge)
        if blocks is not None:
            return blocks
    raise RuntimeError(f"seed {seed}: no feasible start positions in {_ATTEMPTS} draws")  # pragma: no cover


def _draw(rng: random.Random, seed: int, duration: float, followers: int | None = None,
          edge: random.Random | None = None) -> list[Block] | None:
    kind = rng.choice(MODELS)
    n_lead, n_fol, n_cls = rng.randint(*LEADERS), rng.randint(*FOLLOWERS), rng.randint(*DELAY_CLASSES)
    if edge is not None and edge.random() < 0.3:
        n_fol = edge.randint(*FOLLOWERS_MANY)
    n_fol = n_fol if followers is None else int(followers)
    radius = rng.uniform(6.0, 12.0)
    speed = rng.uniform(0.1, 0.3)
    curv = 0.0 if rng.random() < 0.5 else rng.choice([-1.0, 1.0]) / rng.uniform(40.0, 90.0)
    path = _Path((_r(rng.uniform(-30, 30), 2), _r(rng.uniform(-30, 30), 2)), rng.uniform(0, 2 * math.pi), speed, curv)
    dt = rng.choice([0.01, 0.02])
    if edge is not None:
        dt = edge.choice(PERIODS)
    blocks = [
        Block("run", {"duration_s": duration, "control_period_s": dt, "plant_substeps": 2, "seed": seed},
              [f"Generated by `corral generate --seed {seed}`; {duration:g} s at {1 / dt:g} Hz, RK4 substeps per period,",
               "run.seed seeds the nominal-parameter noise and the delay noise."]),
    ]
    model, tau_max = draw_model(rng, kind, edge)
    blocks.append(model)
    control = {"sigma": 0.52, "lambda": 0.86, "K": 10.0, "Xi": 0.05}
    if tau_max is not None:
        control["tau_max"] = tau_max
    blocks.append(Block("control", control,
                        ["The paper's gains (Section V) and K, Xi as in scenarios/paper.toml; tau_max is",
                         "the actuator limit |tau_j| <= tau_max, a row block of the QP"
                         + ("." if tau_max is not None else " (left out: the default applies)."),
                         "No [safety] table: the filter's defaults apply (--filter overrides them)."]))
    world = _World()
    obstacles, constraints = _scene(rng, path, radius, duration, world, edge)
    leaders = list(range(101, 101 + n_lead))
    gaps = [2 * math.pi / n_lead * (1 + rng.uniform(-0.2, 0.2)) for _ in range(n_lead)]
    phase = rng.uniform(0, 2 * math.pi)
    shape = "a line" if curv == 0.0 else f"an arc of radius {1 / abs(curv):.0f} turning {'left' if curv > 0 else 'right'}"
    for j, lid in enumerate(leaders):
        ang = phase + sum(gaps[:j]) * 2 * math.pi / sum(gaps)
        rad = radius * rng.uniform(0.75, 1.1)
        off = (rad * math.cos(ang), rad * math.sin(ang))
        comment = [f"Leaders: a fixed polygon of {n_lead} around a centre moving at {speed:.2f} units/s on {shape}",
                   "(bounded velocity and acceleration, Assumption 1)."] if j == 0 else []
        blocks.append(Block("leader", {"id": lid, "position": path.expr(off)}, comment, array=True))
    followers = list(range(1, n_fol + 1))
    starts = _starts(rng, path.at(0.0), radius, n_fol, world)
    if starts is None:
        return None
    for j, (fid, q0) in enumerate(zip(followers, starts)):
        comment = [f"{n_fol} followers at rest near the initial hull: outside every danger circle and inside every",
                   f"half-plane by >= {START_CLEARANCE}, pairwise >= {START_SEPARATION} apart."] if j == 0 else []
        blocks.append(Block("follower", {"id": fid, "q0": list(q0)}, comment, array=True))
    edges = draw_graph(rng, leaders, followers)
    blocks += delay_blocks(rng, edges, n_cls, leaders, followers, edge)
    return blocks + obstacles + constraints



def generate_toml(seed: int, duration_s: float = 120.0, followers: int | None = None) -> str:
    """The file text of :func:`generate` (``corral generate --seed N`` writes exactly this)."""
    blocks = generate(seed, duration_s, followers)
    header = [f"A generated scenario (seed {seed}): moving leaders, followers with parameter mismatch,",
              "obstacles and half-planes timed to meet the swarm during the run, delay classes of",
              "Section V.  Keys as in scenarios/paper.toml; see docs/campaign.md."]
    return to_toml(blocks, name=f"gen-{seed:04d}", header=header)
