"""Squeezes: the closing-strip rows of agent/safety/squeeze.py, and the squeeze scenario."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agent.safety.squeeze import squeeze_horizon, squeeze_times, stadium_points
from corral.inproc import run_inproc
from wire.scenario import load_scenario

WALL = [(0.0, 1.0, 10.0)]  # y <= 10


def test_a_closing_gap_turns_the_row_normal_along_the_wall() -> None:
    q, dq = np.array([0.3, 9.5]), np.zeros(2)
    p, v, r = np.array([[0.0, -21.0]]), np.array([[0.0, 0.5]]), np.array([30.0])
    p_eff, _, active = stadium_points(q, dq, p, v, r, np.array([5.0]), np.array([True]), WALL,
                                      np.array([[0.1]]), np.array([0.5]))
    assert active[0]
    n = q - p_eff[0]
    assert abs(n[1]) < 1e-12 and n[0] > 0  # horizontal: leave sideways, not into the wall
    # the row's clearance |q - p_eff| - r is the distance to the strip of the predicted chord
    dist_pred = 31.0 - 5.0 * 0.5
    half = math.sqrt(30.0 ** 2 - (dist_pred - 0.1) ** 2)
    assert np.linalg.norm(n) - 30.0 == pytest.approx(0.3 - half, abs=1e-9)


def test_an_obstacle_moving_away_or_far_keeps_its_disc() -> None:
    q, dq = np.array([0.3, 9.5]), np.zeros(2)
    p, r = np.array([[0.0, -21.0]]), np.array([30.0])
    for v in (np.array([[0.0, -0.5]]), np.array([[0.0, 0.0]])):
        p_eff, _, active = stadium_points(q, dq, p, v, r, np.array([5.0]), np.array([True]), WALL,
                                          np.array([[0.1]]), np.array([0.5]))
        assert not active[0] and np.array_equal(p_eff, p)
    # far: 20 below the closing point even at its speed bound over the horizon
    p_eff, _, active = stadium_points(q, dq, np.array([[0.0, -50.0]]), np.array([[0.0, 0.5]]), r, np.array([5.0]),
                                      np.array([True]), WALL, np.array([[0.1]]), np.array([0.5]))
    assert not active[0]


def test_horizon_is_the_bang_bang_escape_time() -> None:
    # D = 30.1 at a = 0.1 * 26: half the way accelerating, half braking: D = a (T/2)^2
    T = squeeze_horizon(30.0, 0.1, 26.0)
    assert 2.6 * (T / 2) ** 2 == pytest.approx(30.1, abs=1e-9)


@pytest.mark.slow
def test_squeeze_scenario_is_safe_only_with_the_squeeze_rows() -> None:
    """Fast closed loop (120 s, 2 followers): the disc-only rows are crushed, the strip rows leave in time."""
    sc = load_scenario("scenarios/squeeze.toml")
    off = run_inproc(msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, squeeze=False))).summary
    on = run_inproc(sc).summary
    assert off["violations"] > 0
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0


def test_a_lid_closing_on_a_rock_turns_the_row_normal_sideways() -> None:
    """Obstacle against obstacle: the strip runs from the lid toward the rock, flat past the tangent plane."""
    lid, rock = np.array([0.0, 11.0]), np.array([0.0, -8.0])
    p, v, r = np.stack([lid, rock]), np.array([[0.0, -0.4], [0.0, 0.0]]), np.array([8.0, 8.0])
    moving = np.array([True, False])
    needed_ob = np.full((2, 2), 0.1)
    for q in (np.array([0.5, 1.5]), np.array([1.0, -0.02])):  # in the gap; just below the rock's tangent plane
        p_eff, _, active = stadium_points(q, np.zeros(2), p, v, r, np.array([10.0, 0.0]), moving, [], np.zeros((2, 0)),
                                          np.array([0.4, 0.0]), needed_ob)
        assert active[0] and not active[1]
        n = q - p_eff[0]
        assert abs(n[1]) < 1e-12 and n[0] > 0  # sideways, not down into the rock
        # the half-chord of the lid predicted 10 s ahead at 0.4 (+ the rock's 0) units/s, `needed` short of the plane
        dist_pred = (19.0 - 8.0) - 10.0 * 0.4
        half = math.sqrt(8.0 ** 2 - (dist_pred - 0.1) ** 2)
        assert np.linalg.norm(n) - 8.0 == pytest.approx(abs(q[0]) - half, abs=1e-9)
    # without the obstacle pairs (needed_ob None) there is no wall: nothing to squeeze against
    _, _, active = stadium_points(np.array([0.5, 1.5]), np.zeros(2), p, v, r, np.array([10.0, 0.0]), moving, [],
                                  np.zeros((2, 0)), np.array([0.4, 0.0]))
    assert not active.any()


def test_the_squeeze_mask_covers_every_active_strip() -> None:
    """squeeze_times is a necessary condition: wherever stadium_points activates a strip, the mask is set."""
    rng = np.random.default_rng(3)
    step = 0.1
    ts = step * np.arange(401)
    # a mover drifting toward the wall y <= 10 and over a static rock
    vel = np.array([[0.3, 0.05], [0.0, 0.0]])
    paths = np.stack([np.stack([-8.0 + 0.3 * ts, 2.0 + 0.05 * ts], axis=1),
                      np.stack([np.full_like(ts, 0.0), np.full_like(ts, 2.0)], axis=1)])
    r = np.array([3.0, 2.0])
    walls = [(0.0, 1.0, 10.0)]
    speed = np.array([math.hypot(0.3, 0.05), 0.0])
    sweep, moving = np.array([4.0, 0.0]), np.array([True, False])
    needed, needed_ob = np.full((2, 1), 0.3), np.full((2, 2), 0.3)
    mask = squeeze_times(paths, r, walls, sweep, moving, speed, needed, needed_ob, step)
    hits = 0
    for _ in range(3000):
        t = rng.uniform(0.0, ts[-2])
        k = int(t / step)
        p = paths[:, k] + (t - ts[k]) * vel
        q = p[0] + rng.uniform(-6.0, 6.0, size=2)
        _, _, active = stadium_points(q, np.zeros(2), p, vel, r, sweep, moving, walls, needed, speed, needed_ob)
        if active.any():
            hits += 1
            assert mask[k] or mask[k + 1]
    assert hits > 50 and not mask.all()


@pytest.mark.slow
def test_pocket_scenario_is_safe_only_with_the_obstacle_strips() -> None:
    """Closed loop (90 s, 2 followers): without the obstacle strips the lid crushes them against the rock."""
    sc = load_scenario("scenarios/pocket.toml")
    assert sc.safety.squeeze_obstacles
    off = run_inproc(msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, squeeze_obstacles=False))).summary
    on = run_inproc(sc).summary
    assert off["violations"] > 0
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0
