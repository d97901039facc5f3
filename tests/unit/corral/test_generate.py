"""The scenario generator: valid over many seeds, deterministic, covering the required ranges, non-trivial."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import tomllib
from functools import lru_cache
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from corral.generate import generate, generate_toml, to_dict, to_toml
from wire.bounds import rate_bound
from wire.expr import Expr
from wire.scenario import Scenario, loads_scenario

SEEDS = range(120)


@lru_cache(maxsize=None)
def scenario(seed: int, duration_s: float = 120.0) -> Scenario:
    """Decoded without the loader's checks (fast); the loader itself is tested over seeds below."""
    return msgspec.convert(tomllib.loads(generate_toml(seed, duration_s)), Scenario)


def positions(exprs: list[list[str]], ts: np.ndarray) -> np.ndarray:
    """(len(ts), n, 2) positions of n expression pairs, evaluated point by point."""
    parsed = [[Expr(x) for x in pair] for pair in exprs]
    return np.array([[[e.jet(float(t))[0] for e in pair] for pair in parsed] for t in ts])


def hull_distance(point: np.ndarray, vertices: np.ndarray) -> float:
    """Distance from ``point`` to the convex hull of ``vertices`` (0 inside)."""
    hull = ConvexHull(vertices)
    # inside iff every facet's half-space holds
    if np.all(hull.equations[:, :2] @ point + hull.equations[:, 2] <= 1e-12):
        return 0.0
    best = math.inf
    for i, j in hull.simplices:
        a, b = vertices[i], vertices[j]
        u = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(point - (a + u * (b - a)))))
    return best


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=0, max_value=999), st.sampled_from([30.0, 120.0, 300.0]))  # seeds >= 1000: held out
def test_every_generated_file_passes_the_loader(seed: int, duration_s: float) -> None:
    sc = loads_scenario(generate_toml(seed, duration_s), f"seed {seed}")
    assert sc.run.duration_s == duration_s
    assert sc.run.seed == seed


@settings(max_examples=15, deadline=None)
@given(st.integers(min_value=0, max_value=999))
def test_same_seed_same_file_and_the_text_round_trips(seed: int) -> None:
    text = generate_toml(seed)
    assert generate_toml(seed) == text
    blocks = generate(seed)
    assert tomllib.loads(to_toml(blocks, name="x")) == to_dict(blocks, name="x")
    # the text decodes to the same scenario as the generator's own dictionary
    assert msgspec.convert(tomllib.loads(text), Scenario) == msgspec.convert(to_dict(blocks, name=f"gen-{seed:04d}"), Scenario)


def test_different_seeds_give_different_scenarios() -> None:
    texts = {generate_toml(seed) for seed in range(30)}
    assert len(texts) == 30


def test_the_ranges_are_covered() -> None:
    scs = [scenario(s) for s in SEEDS]
    assert {sc.model.kind for sc in scs} == {"planar2", "pointmass"}
    assert {len(sc.follower) for sc in scs} == set(range(3, 21))
    assert {len(sc.delay_class) for sc in scs} == set(range(3, 9))
    assert {len(sc.leader) for sc in scs} <= set(range(3, 6))
    forms = {"abs(sin(", "sin(", "cos("}
    seen = {f for sc in scs for dc in sc.delay_class for f in forms if f in dc.delay_s}
    assert seen == forms
    assert any("t" not in dc.delay_s for sc in scs for dc in sc.delay_class)  # constants too
    assert all(sc.constraint for sc in scs)
    # parameter mismatch up to the edge of the box: some true parameter sits exactly on an edge
    boxed = [sc for sc in scs if sc.model.param_bounds is not None]
    on_edge = sum(any(v in (lo, hi) for v, (lo, hi) in zip(sc.model.true_params, sc.model.param_bounds)) for sc in boxed)
    assert on_edge > len(boxed) // 2
    # what users write: optional keys left out, both models with and without a box, every period
    assert {(sc.model.kind, sc.model.param_bounds is None) for sc in scs} == set(itertools.product(
        ("planar2", "pointmass"), (False, True)))
    texts = [generate_toml(s) for s in SEEDS]
    assert sum("tau_max =" not in t for t in texts) > 10 and sum("tau_max =" in t for t in texts) > 10
    assert any(t.count("noise_s =") < t.count("[[delay_class]]") for t in texts)
    assert {sc.run.control_period_s for sc in scs} == {round(0.01 + 0.005 * i, 3) for i in range(9)}
    # moving obstacles 2-5 times faster than the swarm (the leaders' speed), and schedules near Assumption 2
    fast = 0
    for sc in scs:
        ts = np.linspace(0.0, sc.run.duration_s, 121)
        v_lead = max(np.linalg.norm([Expr(x).jet(t)[1] for x in ld.position]) for ld in sc.leader for t in ts[:3])
        v_ob = [max(np.linalg.norm([Expr(x).jet(t)[1] for x in ob.position]) for t in ts[:3]) for ob in sc.obstacle]
        fast += any(2.0 * v_lead - 1e-9 <= v <= 5.0 * v_lead + 1e-9 for v in v_ob)
    assert fast > len(scs) // 4
    rates = [rate_bound(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.duration_s) for sc in scs for dc in sc.delay_class]
    assert max(rates) > 0.85 and max(rates) < 1.0


@pytest.mark.parametrize("seed", SEEDS[:25])
def test_every_scenario_has_moving_and_static_obstacles(seed: int) -> None:
    sc = scenario(seed)
    ts = np.array([0.0, sc.run.duration_s])
    pos = positions([ob.position for ob in sc.obstacle], ts)
    moved = np.linalg.norm(pos[1] - pos[0], axis=1)
    assert (moved > 1.0).sum() >= 1
    assert (moved == 0.0).sum() >= 1


@pytest.mark.parametrize("seed", SEEDS[:25])
def test_start_positions_are_feasible(seed: int) -> None:
    sc = scenario(seed)
    q0 = np.array([f.q0 for f in sc.follower])
    assert all(f.dq0 is None for f in sc.follower)
    for i, j in itertools.combinations(range(len(q0)), 2):
        assert np.linalg.norm(q0[i] - q0[j]) >= 1.5 - 1e-9
    obs = positions([ob.position for ob in sc.obstacle], np.array([0.0]))[0]
    for ob, c in zip(sc.obstacle, obs):
        assert np.all(np.linalg.norm(q0 - c, axis=1) - ob.radius >= 1.5 - 1e-3)
    for con in sc.constraint:
        a = np.array(con.a)
        assert np.all((con.b - q0 @ a) / np.linalg.norm(a) >= 1.5 - 1e-3)


@pytest.mark.parametrize("seed", SEEDS[:25])
def test_paths_are_smooth_and_delays_obey_assumption_2(seed: int) -> None:
    sc = scenario(seed)
    for ld in sc.leader:
        for text in ld.position:
            jets = np.array([Expr(text).jet(t) for t in np.linspace(0, sc.run.duration_s, 241)])
            assert np.abs(jets[:, 1]).max() < 0.35 and np.abs(jets[:, 2]).max() < 0.01
    for ob in sc.obstacle:  # obstacles: bounded speed and acceleration too (what a filter can be asked to beat)
        jets = np.array([[Expr(x).jet(t) for x in ob.position] for t in np.linspace(0, sc.run.duration_s, 241)])
        # the fast ones at up to 5 times the swarm's 0.3 units/s
        assert np.linalg.norm(jets[:, :, 1], axis=1).max() < 1.6 and np.linalg.norm(jets[:, :, 2], axis=1).max() < 0.05
    for dc in sc.delay_class:
        values = [Expr(dc.delay_s).jet(t)[0] for t in np.linspace(0, sc.run.duration_s, 1201)]
        assert min(values) >= -1e-9 and max(values) + dc.noise_s <= 1.1  # up to 0.8 s; 1.1 s at the rate limit
        assert rate_bound(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.duration_s) < 0.95


@pytest.mark.parametrize("seed", SEEDS[:25])
def test_a_moving_obstacle_crosses_the_leaders_hull(seed: int) -> None:
    """Non-trivial: some moving danger circle overlaps the leaders' hull during the run."""
    sc = scenario(seed)
    ts = np.arange(0.0, sc.run.duration_s + 1e-9, 1.0)
    lead = positions([ld.position for ld in sc.leader], ts)
    obs = positions([ob.position for ob in sc.obstacle], ts)
    moving = [k for k in range(len(sc.obstacle)) if np.linalg.norm(obs[-1, k] - obs[0, k]) > 1.0]
    closest = min(hull_distance(obs[i, k], lead[i]) - sc.obstacle[k].radius for k in moving for i in range(len(ts)))
    assert closest < 0.0
    # and it is not there from the start: the crossing happens during the run
    first = min(hull_distance(obs[0, k], lead[0]) - sc.obstacle[k].radius for k in moving)
    assert first > closest


def test_cli_writes_the_generated_file(tmp_path: Path) -> None:
    out = tmp_path / "g.toml"
    proc = subprocess.run([sys.executable, "-m", "corral.cli", "generate", "--seed", "7", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == generate_toml(7)
    assert "# moving obstacle crossing the path" in out.read_text()
    stdout = subprocess.run([sys.executable, "-m", "corral.cli", "generate", "--seed", "7", "--duration", "60"],
                            capture_output=True, text=True, timeout=60)
    assert stdout.returncode == 0 and stdout.stdout == generate_toml(7, 60.0)


@pytest.mark.parametrize("argv", [["--seed", "1", "--duration", "-3"], ["--seed", "-1"], ["--seed", "1", "--duration", "nan"]])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path: Path, argv: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "corral.cli", "generate", *argv, "--out", str(tmp_path / "x.toml")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.toml").exists()


def test_the_default_campaign_seeds_load() -> None:
    for seed in range(1, 51):  # `corral campaign --generate 50` uses seeds 1..50
        loads_scenario(generate_toml(seed), f"gen-{seed:04d}")


def _valid(seed: int) -> None:
    """Loads through the loader, with no warning (no clipped delay, true parameters inside the
    followers' box) and the default box of a file without param_bounds positive definite."""
    import logging

    from plant.params import parameter_box
    from wire.param_box import first_singular_corner

    log = logging.getLogger("wire.scenario")
    seen: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = seen.append  # type: ignore[method-assign]
    log.addHandler(handler)
    try:
        sc = loads_scenario(generate_toml(seed), f"gen-{seed:04d}")
    finally:
        log.removeHandler(handler)
    assert not seen, [r.getMessage() for r in seen]
    box = parameter_box(sc)
    assert first_singular_corner(sc.model.kind, box) is None
    assert all(lo <= v <= hi for v, (lo, hi) in zip(sc.model.true_params, box))


@pytest.mark.parametrize("seed", range(1, 51))  # the development seeds
def test_every_development_seed_loads_and_is_valid(seed: int) -> None:
    _valid(seed)


@pytest.mark.slow
def test_two_hundred_seeds_load_and_are_valid() -> None:
    for seed in range(200):  # below 1000: the held-out seeds are never generated here
        _valid(seed)
