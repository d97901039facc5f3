"""Squeezes: the closing-strip rows of agent/squeeze.py, and the squeeze scenario."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agent.squeeze import squeeze_horizon, stadium_points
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
