"""The generator's model, delay classes and communication graph (see :mod:`corral.generate`)."""

from __future__ import annotations

import itertools
import random

from .scenario_toml import Block
from .scenario_toml import rnd as _r

__all__ = ["draw_model", "draw_graph", "delay_blocks", "MAX_DELAY_RATE"]

#: largest |dT/dt| of a generated schedule plus its noise (Assumption 2 needs < 1)
MAX_DELAY_RATE = 0.6


def draw_model(rng: random.Random, kind: str) -> tuple[Block, float]:
    """Parameter box, true parameters up to its edges, nominal parameters and their noise."""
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
    block = Block("model", {"kind": kind, "true_params": true, "nominal_params": nominal, "nominal_noise": noise, "param_bounds": box},
                  [f"{kind}: theta = ({names}).  The true parameters are drawn up to the edges of the",
                   "known box (param_bounds, used by the projection of (12) and by R-CBF); the controller",
                   "knows only nominal_params + U(-nominal_noise, nominal_noise) per follower."])
    tau_max = rng.uniform(30.0, 200.0)
    if kind == "pointmass":  # the actuator must beat the unknown constant force with room to spare
        tau_max = max(tau_max, 10.0 * max(abs(b) for b in box[1] + box[2]))
    return block, _r(tau_max, 1)


def _delay(rng: random.Random) -> tuple[str, float, str]:
    """(delay_s, noise_s, what) of one class: the forms of Section V within the rate bound."""
    noise = rng.choice([0.0, 0.05, 0.1])
    budget = MAX_DELAY_RATE - 0.5 * noise * 0.5  # the noise adds noise_s * noise_rate / 2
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


def delay_blocks(rng: random.Random, edges: list[tuple[int, int]], n_classes: int, leaders: list[int], followers: list[int]) -> list[Block]:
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
        delay_s, noise, what = _delay(rng)
        blocks.append(Block("delay_class", {"name": f"T{i + 1}", "edges": [list(e) for e in sorted(cls)], "delay_s": delay_s, "noise_s": noise},
                            [f"delay class {i + 1}: {what}" + (f", plus smooth noise in [0, {noise}]" if noise else "")], array=True))
    return blocks

