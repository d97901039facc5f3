"""The generator's model, delay classes and communication graph (see :mod:`corral.generate`)."""

from __future__ import annotations

import itertools
import math
import random

from wire.param_box import default_box

from .scenario_toml import Block
from .scenario_toml import rnd as _r

__all__ = ["draw_model", "draw_graph", "delay_blocks", "MAX_DELAY_RATE", "EDGE_DELAY_RATE", "OPTIONAL_ABSENT"]

#: |dT/dt| budget of most generated schedules plus their noise (Assumption 2 needs < 1)
MAX_DELAY_RATE = 0.6
#: the budget of the schedules drawn up to the Assumption-2 limit: the loader's rate bound adds at most
#: 5 % (its grid padding h/2 |T''| with w <= 2 rad/s), so the bound stays below 0.93 < 1
EDGE_DELAY_RATE = 0.88
#: probability that an optional key is left out (what a user writing a scenario often does)
OPTIONAL_ABSENT = {"param_bounds": 0.3, "tau_max": 0.25, "noise_s": 0.5}


def draw_model(rng: random.Random, kind: str, edge: random.Random | None = None) -> tuple[Block, float | None]:
    """Parameter box, true parameters up to its edges, nominal parameters and their noise.

    ``edge`` (a second stream, so the first one draws what it always drew) leaves out
    ``param_bounds`` (the true parameters are then drawn up to the edges of the default box,
    :func:`wire.param_box.default_box`, which the followers use) and ``tau_max`` (None: the
    default applies) with the probabilities of :data:`OPTIONAL_ABSENT`.
    """
    while True:
        if kind == "planar2":
            nominal = [rng.uniform(0.9, 1.3), rng.uniform(0.05, 0.15), rng.uniform(0.3, 0.5)]
        else:
            nominal = [rng.uniform(0.5, 3.0), 0.0, 0.0]
        box = []
        for i, v in enumerate(nominal):
            if kind == "pointmass" and i > 0:
                g = rng.uniform(0.2, 3.0)
                box.append([_r(-g), _r(g)])
            else:
                box.append([_r(max(v * (1 - rng.uniform(0.2, 0.6)), 0.0)), _r(v * (1 + rng.uniform(0.2, 0.6)))])
        # Property 2 over the whole box: det M = a3 (a1 - a3) - a2^2 > 0 at every corner
        if kind == "pointmass" or all(a3 * (a1 - a3) - a2 * a2 > 0.02 for a1, a2, a3 in itertools.product(*box)):
            break
    true = []
    for lo, hi in box:
        u = rng.random()
        # 40 %: exactly on an edge of the known box -- the worst mismatch the filter is promised
        frac = 0.0 if u < 0.2 else 1.0 if u < 0.4 else rng.random()
        true.append(_r(lo + frac * (hi - lo)))
    nominal = [_r(v) for v in nominal]
    room = min(min(v - lo, hi - v) for v, (lo, hi) in zip(nominal, box))
    noise = _r(max(min(rng.uniform(0.0, 0.1), room), 0.0))
    names = "a1, a2, a3" if kind == "planar2" else "m, g1, g2 (mass, constant force)"
    tau_max = rng.uniform(30.0, 200.0)
    if kind == "pointmass":  # the actuator must beat the unknown constant force with room to spare
        tau_max = max(tau_max, 10.0 * max(abs(b) for b in box[1] + box[2]))
    values = {"kind": kind, "true_params": true, "nominal_params": nominal, "nominal_noise": noise, "param_bounds": box}
    comment = [f"{kind}: theta = ({names}).  The true parameters are drawn up to the edges of the",
               "known box (param_bounds, used by the projection of (12) and by R-CBF); the controller",
               "knows only nominal_params + U(-nominal_noise, nominal_noise) per follower."]
    if edge is not None and edge.random() < OPTIONAL_ABSENT["param_bounds"]:
        known = default_box(kind, nominal, noise)
        values.pop("param_bounds")
        values["true_params"] = [_r(lo + (0.0 if u < 0.2 else 1.0 if u < 0.4 else edge.random()) * (hi - lo))
                                 for (lo, hi), u in ((pair, edge.random()) for pair in known)]
        # rounding may step outside the box by 5e-7: clamp back inside
        values["true_params"] = [min(max(v, float(lo)), float(hi)) for v, (lo, hi) in zip(values["true_params"], known)]
        comment = [f"{kind}: theta = ({names}).  No param_bounds: the followers use the default box",
                   "(wire.param_box.default_box, nominal +-50 % shrunk to a well positive-definite inertia);",
                   "the true parameters are drawn up to its edges."]
    absent_tau = edge is not None and edge.random() < OPTIONAL_ABSENT["tau_max"]
    if absent_tau and kind == "pointmass" and 10.0 * max(abs(b) for b in box[1] + box[2]) > 200.0:
        absent_tau = False  # the default 200 must still beat the constant force with room to spare
    return Block("model", values, comment), None if absent_tau else _r(tau_max, 1)


def _delay(rng: random.Random, rate: float = MAX_DELAY_RATE) -> tuple[str, float, str]:
    """(delay_s, noise_s, what) of one class: the forms of Section V within the rate bound ``rate``."""
    noise = rng.choice([0.0, 0.05, 0.1])
    budget = rate - 0.5 * noise * 0.5  # the noise adds noise_s * noise_rate / 2
    if rate > MAX_DELAY_RATE:  # a schedule at its rate budget: a w = budget, w <= 2 rad/s
        form = rng.choice(["sin", "cos", "abssin"])
        a = _r(rng.uniform(0.5 * budget, 0.5), 3)
        w = math.floor(1000.0 * budget / a) / 1000.0
        b = max(_r(rng.uniform(min(a, 0.3), 0.3), 3), a)
        if form == "abssin":
            return f"{b!r} + {a!r}*abs(sin({w!r}*t))", noise, "b + a |sin(w t)|"
        return f"{b!r} + {a!r}*{form}({w!r}*t)", noise, f"b + a {form}(w t)"
    form = rng.choice(["const", "sin", "cos", "abssin", "sincos"])
    a = _r(rng.uniform(0.02, 0.2), 3)
    b = max(_r(rng.uniform(a, 0.3), 3), a)  # b >= a: the schedule never goes negative
    w = min(rng.uniform(0.2, 2.0), budget / a)
    if form == "const":
        return repr(_r(rng.uniform(0.0, 0.4), 3)), noise, "constant"
    if form == "abssin":
        return f"{b!r} + {a!r}*abs(sin({_r(w, 3)!r}*t))", noise, "b + a |sin(w t)|"
    if form in ("sin", "cos"):
        return f"{b!r} + {a!r}*{form}({_r(w, 3)!r}*t)", noise, f"b + a {form}(w t)"
    c = _r(rng.uniform(0.02, 0.1), 3)
    w1, w2 = min(w, 0.5 * budget / a), min(rng.uniform(0.2, 1.0), 0.5 * budget / c)
    return (f"{_r(b + c, 3)!r} + {a!r}*sin({_r(w1, 3)!r}*t) + {c!r}*cos({_r(w2, 3)!r}*t)", noise,
            "b + a sin(w1 t) + c cos(w2 t)")


def draw_graph(rng: random.Random, leaders: list[int], followers: list[int]) -> list[tuple[int, int]]:
    """Edges [from, to]: each follower hears a leader or an earlier follower (so all are reached), plus extras."""
    edges: set[tuple[int, int]] = set()
    for k, f in enumerate(followers):
        if k == 0 or rng.random() < 0.5:
            edges.add((rng.choice(leaders), f))
        else:
            edges.add((rng.choice(followers[:k]), f))
        for _ in range(rng.randint(1, 2)):  # further in-neighbours, leaders or followers, cycles allowed
            src = rng.choice(leaders + followers)
            if src != f:
                edges.add((src, f))
    return sorted(edges)


def delay_blocks(rng: random.Random, edges: list[tuple[int, int]], n_classes: int, leaders: list[int], followers: list[int],
                 edge: random.Random | None = None) -> list[Block]:
    """The delay classes; ``edge`` (a second stream) draws some schedules' rates up to
    :data:`EDGE_DELAY_RATE` and leaves out ``noise_s`` where it is 0."""
    pool = [(s, d) for s in leaders + followers for d in followers if s != d]
    rest = [e for e in pool if e not in edges]
    rng.shuffle(rest)
    edges = list(edges)
    while len(edges) < n_classes:
        edges.append(rest.pop())
    rng.shuffle(edges)
    classes: list[list[tuple[int, int]]] = [[e] for e in edges[:n_classes]]
    for e in edges[n_classes:]:
        rng.choice(classes).append(e)
    blocks = []
    for i, cls in enumerate(classes):
        rate = edge.uniform(MAX_DELAY_RATE, EDGE_DELAY_RATE) if edge is not None and edge.random() < 0.4 else MAX_DELAY_RATE
        delay_s, noise, what = _delay(rng, rate)
        values: dict = {"name": f"T{i + 1}", "edges": [list(e) for e in sorted(cls)], "delay_s": delay_s, "noise_s": noise}
        if noise == 0.0 and edge is not None and edge.random() < OPTIONAL_ABSENT["noise_s"]:
            values.pop("noise_s")
        blocks.append(Block("delay_class", values,
                            [f"delay class {i + 1}: {what}" + (f", plus smooth noise in [0, {noise}]" if noise else "")
                             + (f", |dT/dt| up to {rate:.2f}" if rate > MAX_DELAY_RATE else "")], array=True))
    return blocks

