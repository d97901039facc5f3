"""Every figure a run summary reports, computed another way: the containment error (a direct loop
over the followers), its lower bound for any safe controller (closed forms and a dense sampling of
the free set's boundary) and the excess, min s and violations over the plant's substeps (a
hand-built trajectory whose closest approach falls between two control ticks, exactly on the
boundary s = 0), and the boundary value s = 0 itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.barriers import geometry_of
from plant.free_set import free_set_distance, in_free_set
from runtime.metrics import Metrics
from wire.paths import PathSet
from wire.scenario import Scenario, load_scenario, loads_scenario
from wire.overrides import with_overrides
from world.core import World
from world.tick import BOUND_EVERY, TickCore, true_s

PAPER = "scenarios/paper.toml"


def scenario(followers: list[tuple[float, float]], obstacles: list[tuple[str, str, float]] = (),
             constraints: list[tuple[list[float], float]] = (), period: str = "0.02", substeps: int = 2,
             leader: tuple[str, str] = ("0", "0")) -> Scenario:
    """A point-mass scenario: one leader (so every follower's target is the leader), exact models."""
    fol = "".join(f"[[follower]]\nid = {i + 2}\nq0 = [{x!r}, {y!r}]\n" for i, (x, y) in enumerate(followers))
    edges = ", ".join(f"[1, {i + 2}]" for i in range(len(followers)))
    obs = "".join(f'[[obstacle]]\nid = {50 + k}\nposition = ["{px}", "{py}"]\nradius = {r!r}\n'
                  for k, (px, py, r) in enumerate(obstacles))
    cons = "".join(f"[[constraint]]\na = {a}\nb = {b!r}\n" for a, b in constraints)
    return loads_scenario(f"""
[run]
duration_s = 10.0
control_period_s = {period}
plant_substeps = {substeps}
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
[control]
sigma = 1.0
lambda = 1.0
K = 1.0
Xi = 1.0
[[leader]]
id = 1
position = ["{leader[0]}", "{leader[1]}"]
{fol}
[[delay_class]]
edges = [{edges}]
delay_s = "0.1"
{obs}{cons}""", "x.toml")


def close(core: TickCore, sc: Scenario, k: int, q: np.ndarray) -> np.ndarray:
    """Phase 4 of tick k with the true s of q, no torque, every follower unfiltered."""
    lp = PathSet([ld.position for ld in sc.leader], 2, sc.run.control_period_s).at_tick(k)[0]
    op = PathSet([ob.position for ob in sc.obstacle], 2, sc.run.control_period_s).at_tick(k)[0]
    m = len(sc.follower)
    s = true_s(q, op, core.geom)
    return core.close(k, q, np.zeros_like(q), lp, op, s, ["nominal"] * m, np.zeros_like(q), np.zeros((m, 3)))


# -- the containment error (issue 27: the error per follower, not per coordinate) ------------------

def test_the_containment_error_is_per_follower_by_a_direct_loop() -> None:
    """Three followers at offsets (3, 4), (0, 1), (-2, 0) from their target (the leader at the origin):
    the errors are 5, 1, 2 (per coordinate they would be |(3, 0, -2)| and |(4, 1, 0)|)."""
    sc = scenario([(3.0, 4.0), (0.0, 1.0), (-2.0, 0.0)])
    core = TickCore(sc)
    q = np.array([[3.0, 4.0], [0.0, 1.0], [-2.0, 0.0]])
    err = close(core, sc, 0, q)
    loop = [math.hypot(*(q[i] - np.zeros(2))) for i in range(3)]
    assert err.shape == (3,) and np.allclose(err, loop) and np.allclose(loop, [5.0, 1.0, 2.0])
    close(core, sc, 1, q * 0.5)  # the worst follower's error 2.5 at tick 1
    ce = core.metrics.summary()["containment_error"]
    assert ce["mean"] == pytest.approx((5.0 + 2.5) / 2) and ce["max"] == 5.0 and ce["final"] == 2.5


def test_the_paper_scenario_errors_are_one_per_follower() -> None:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    core = TickCore(sc)
    rng = np.random.default_rng(27)
    q = rng.uniform(-20, 20, size=(len(sc.follower), 2))
    lp = PathSet([ld.position for ld in sc.leader], 2, sc.run.control_period_s).at_tick(0)[0]
    err = close(core, sc, 0, q)
    target = core.W @ lp
    assert err.shape == (10,)
    assert np.allclose(err, [math.dist(q[i], target[i]) for i in range(10)])


# -- s = 0 exactly is a violation ------------------------------------------------------------------

def test_a_follower_exactly_on_its_boundary_is_a_violation() -> None:
    mx = Metrics([2, 3], ["ob", "c1"], 0.02)
    s = np.array([[1.0, 0.0], [5e-324, 2.0]])  # exactly 0, and the smallest positive float
    mx.observe(0.0, s, np.zeros(2), ["nominal", "nominal"], np.zeros((2, 2)))
    out = mx.summary()
    assert out["violations"] == 1 and out["violating_pairs"] == ["2:c1"] and out["min_s"]["overall"] == 0.0
    sub = Metrics([2, 3], ["ob", "c1"], 0.02)
    sub.observe_substeps(np.array([0.01, 0.02]), np.stack([np.ones((2, 2)), s]))
    assert sub.summary()["violating_pairs"] == ["2:c1"]


# -- min s over the plant's substeps ----------------------------------------------------------------

def test_min_s_is_taken_at_every_substep_end_not_only_at_ticks() -> None:
    """A follower at rest at (0.125, 0), a disc of radius 2 whose centre moves along (t, 2): the
    clearance |q - p|^2 - R^2 = (t - 0.125)^2 is exactly 0 at t = 0.125, the end of the first of two
    substeps of the period [0, 0.25], and 0.015625 at both ticks."""
    sc = scenario([(0.125, 0.0)], obstacles=[("t", "2.0", 2.0)], period="0.25", substeps=2)
    world, core = World(sc), TickCore(sc)
    s0 = true_s(world.q, world.obstacles.at_tick(0)[0], core.geom)
    close(core, sc, 0, world.q)
    world.advance(np.zeros((1, 2)))
    core.substeps(world.substep_t, world.substep_s)
    assert list(world.substep_t) == [0.125, 0.25]
    assert s0[0, 0] == 0.015625 and world.substep_s[0, 0, 0] == 0.0 and world.substep_s[1, 0, 0] == 0.015625
    out = core.metrics.summary()
    assert out["min_s"]["overall"] == 0.0 and out["violations"] == 1
    assert core.metrics.min_s_t[0, 0] == 0.125
    ticks_only = TickCore(sc)
    close(ticks_only, sc, 0, world.q)
    assert ticks_only.metrics.summary()["violations"] == 0  # the ticks alone never see it


# -- the lower bound of the containment error and the excess -----------------------------------------

def _boundary_samples(centres: np.ndarray, radii: np.ndarray, con_a: np.ndarray, con_b: np.ndarray,
                      around: np.ndarray, n: int = 20000) -> np.ndarray:
    """Dense points on every circle and on every line near ``around`` (the nearest point of F to a
    point outside F lies on the boundary)."""
    pts = []
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    for c, r in zip(centres, radii):
        pts.append(c + r * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    for a, b in zip(con_a, con_b):
        foot = around - (a @ around - b) / (a @ a) * a
        tan = np.array([-a[1], a[0]]) / np.linalg.norm(a)
        pts.append(foot + np.linspace(-40.0, 40.0, n)[:, None] * tan)
    return np.concatenate(pts)


def brute_distance(y: np.ndarray, centres: np.ndarray, radii: np.ndarray, con_a: np.ndarray,
                   con_b: np.ndarray) -> float:
    if in_free_set(y[None], centres, radii, con_a, con_b)[0]:
        return 0.0
    pts = _boundary_samples(centres, radii, con_a, con_b, y)
    ok = in_free_set(pts, centres, radii, con_a, con_b, tol=1e-12)
    return float(np.linalg.norm(pts[ok] - y, axis=1).min())


def test_the_distance_to_the_free_set_in_closed_forms() -> None:
    c, r = np.array([[0.0, 0.0]]), np.array([2.0])
    none_a, none_b = np.zeros((0, 2)), np.zeros(0)
    assert free_set_distance(np.array([[0.5, 0.0]]), c, r, none_a, none_b)[0] == pytest.approx(1.5)
    assert free_set_distance(np.array([[3.0, 0.0]]), c, r, none_a, none_b)[0] == 0.0
    assert free_set_distance(np.array([[2.0, 0.0]]), c, r, none_a, none_b)[0] == 0.0  # on the circle: free
    a, b = np.array([[0.0, 2.0]]), np.array([2.0])  # y <= 1
    assert free_set_distance(np.array([[7.0, 3.0]]), np.zeros((0, 2)), np.zeros(0), a, b)[0] == pytest.approx(2.0)
    # two unit discs at (+-0.6, 0): the origin is inside both; the nearest free points are where the
    # circles cross, (0, +-0.8)
    c2, r2 = np.array([[-0.6, 0.0], [0.6, 0.0]]), np.array([1.0, 1.0])
    assert free_set_distance(np.zeros((1, 2)), c2, r2, none_a, none_b)[0] == pytest.approx(0.8)
    # a disc against the wall y <= 1: radius 2 at (0, 0); a point at (0, 0.5) has the free points
    # where the circle meets the line: (+-sqrt 3, 1)
    assert free_set_distance(np.array([[0.0, 0.5]]), c, r, np.array([[0.0, 1.0]]), np.array([1.0]))[0] == \
        pytest.approx(math.hypot(math.sqrt(3.0), 0.5))
    # the wall y <= 1 beside a disc of radius 5: the nearest free point is on the circle, (5, 0)
    assert free_set_distance(np.zeros((1, 2)), c, np.array([5.0]), np.array([[0.0, 1.0]]), np.array([1.0]))[0] == 5.0
    # an empty free set: the triangle x <= 1, y <= 1, x + y >= -1 inside a disc of radius 5
    tri_a, tri_b = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]), np.array([1.0, 1.0, 1.0])
    assert free_set_distance(np.zeros((1, 2)), c, np.array([5.0]), tri_a, tri_b)[0] == math.inf


def test_the_distance_to_the_free_set_against_dense_boundary_sampling() -> None:
    rng = np.random.default_rng(1677)
    checked = 0
    for _ in range(25):
        no, nc = int(rng.integers(1, 5)), int(rng.integers(0, 3))
        centres = rng.uniform(-4, 4, size=(no, 2))
        radii = rng.uniform(0.5, 3.0, size=no)
        ang = rng.uniform(0, 2 * np.pi, size=nc)
        con_a = np.stack([np.cos(ang), np.sin(ang)], axis=1) * rng.uniform(0.5, 2.0, size=(nc, 1))
        con_b = rng.uniform(1.0, 5.0, size=nc) * np.linalg.norm(con_a, axis=1)
        y = rng.uniform(-4, 4, size=(6, 2))
        got = free_set_distance(y, centres, radii, con_a, con_b)
        for i in range(6):
            want = brute_distance(y[i], centres, radii, con_a, con_b)
            if not math.isfinite(got[i]):
                assert not np.isfinite(want) or want > 30  # nothing free near
                continue
            # the samples are >= the exact answer, and within the sampling step of it
            assert got[i] <= want + 1e-9 and want <= got[i] + 2e-3, (i, got[i], want)
            checked += got[i] > 0
    assert checked > 30


def test_the_bound_and_the_excess_of_a_hand_built_tick() -> None:
    """Target (the leader) at the origin inside a disc of radius 2: the bound is 2; the two followers
    stand 5 and 1 from the target, so the error is 5 and the excess 3."""
    sc = scenario([(3.0, 4.0), (0.0, 2.5)], obstacles=[("0", "0", 2.0)])
    core = TickCore(sc)
    close(core, sc, 0, np.array([[3.0, 4.0], [0.0, 2.5]]))
    close(core, sc, 1, np.array([[3.0, 4.0], [0.0, 2.5]]))  # not a bound sample (BOUND_EVERY > 1)
    ce = core.metrics.summary()["containment_error"]
    assert BOUND_EVERY > 1 and ce["bound_samples"] == 1
    assert ce["bound_mean"] == pytest.approx(2.0) and ce["excess_mean"] == pytest.approx(3.0)


def test_the_paper_bound_on_its_first_samples_against_boundary_sampling() -> None:
    """The bound the tick core reports on the paper scenario, sampled every 15 s over the first 300 s,
    against the largest over followers of the brute-force distance of each target to F(t)."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    core = TickCore(sc)
    dt = sc.run.control_period_s
    lps = PathSet([ld.position for ld in sc.leader], 2, dt)
    ops = PathSet([ob.position for ob in sc.obstacle], 2, dt)
    g = geometry_of(sc)
    want = []
    for k in range(0, 15000, 75 * BOUND_EVERY):
        target = core.W @ lps.at_tick(k)[0]
        op = ops.at_tick(k)[0]
        want.append(max(brute_distance(target[i], op, g.radii, g.con_a, g.con_b) for i in range(10)))
        close(core, sc, k, target + 0.25)
    ce = core.metrics.summary()["containment_error"]
    assert ce["bound_samples"] == len(want) and max(want) > 1.0
    assert ce["bound_mean"] == pytest.approx(float(np.mean(want)), abs=2e-3)
    assert ce["excess_mean"] == pytest.approx(math.hypot(0.25, 0.25) - float(np.mean(want)), abs=2e-3)


@pytest.mark.slow
def test_the_paper_bound_over_the_whole_run_is_1_677() -> None:
    """The paper scenario's lower bound, every BOUND_EVERY ticks over 900 s: 1.677 (computed
    independently), 44.1 % of the samples above 1 after 60 s."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    core = TickCore(sc)
    dt = sc.run.control_period_s
    lps = PathSet([ld.position for ld in sc.leader], 2, dt)
    for k in range(0, 45000, BOUND_EVERY):
        close(core, sc, k, core.W @ lps.at_tick(k)[0])
    ce = core.metrics.summary()["containment_error"]
    assert ce["bound_samples"] == 4500 and ce["bound_mean"] == pytest.approx(1.677, abs=5e-4)
