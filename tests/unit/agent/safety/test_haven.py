"""Havens (agent/safety/haven.py): when a pocket is seen, where the way out goes, when it ends, and a closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.safety.haven import CHECK_STEPS, TAU_STEP_S, HavenEscape, HavenParams, haven_horizon
from corral.generate import generate_toml
from corral.inproc import run_inproc
from wire.scenario import loads_scenario

V_CAP = 0.2


def _haven(radii: list[float], moving: list[bool], walls: tuple[tuple[float, float, float], ...] = (),
           so: float = 0.05, horizon_s: float = 10.0, jerk: float = 0.0) -> HavenEscape:
    n = len(radii) + len(walls)
    return HavenEscape(HavenParams(radii=np.array(radii), moving=np.array(moving), walls=walls,
                                   standoffs=np.full(n, so), jerk=np.full(len(radii), jerk), v_cap=V_CAP,
                                   a_max=1.0, horizon_s=horizon_s))


def _nothing() -> np.ndarray:
    return np.zeros(2)


def _clearance(x: np.ndarray, centre: np.ndarray, r: float) -> float:
    return float(np.hypot(*(x - centre))) - r


# a rock of radius 2 at the origin; a follower resting on its top; a mover of radius 1 coming down on it
ROCK, MOVER = np.array([0.0, 0.0]), np.array([0.0, 4.5])
Q_ON_ROCK = np.array([0.0, 2.02])
P0 = np.array([ROCK, MOVER])
V_DOWN = np.array([[0.0, 0.0], [0.0, -0.2]])
A0 = np.zeros((2, 2))


def test_a_mover_coming_down_on_a_follower_held_at_a_rock_is_a_pocket_and_the_haven_is_off_its_path() -> None:
    hv = _haven([2.0, 1.0], [False, True])
    acc = hv.accel(Q_ON_ROCK, np.zeros(2), P0, V_DOWN, A0, _nothing)
    assert hv.active and hv.count == 1 and acc is not None
    assert hv.haven is not None
    # the haven is out of the mover's column (|x| > its radius and the buffer) and not inside the rock
    assert abs(float(hv.haven[0])) > 1.0 + float(hv.buffer[1]) - 1e-9
    assert _clearance(hv.haven, ROCK, 2.0) >= min(_clearance(Q_ON_ROCK, ROCK, 2.0), float(hv.buffer[0])) - 1e-9
    # the first step goes toward it, at the velocity loop's gain, within a_max
    assert float(acc @ (hv.haven - Q_ON_ROCK)) > 0.0 and float(np.hypot(*acc)) <= 1.0 + 1e-12


def test_no_haven_when_nothing_comes_the_follower_is_free_or_the_mover_passes_by() -> None:
    hv = _haven([2.0, 1.0], [False, True])
    assert hv.accel(Q_ON_ROCK, np.zeros(2), P0, np.zeros((2, 2)), A0, _nothing) is None  # the mover stands
    assert hv.accel(Q_ON_ROCK, np.zeros(2), P0, -V_DOWN, A0, _nothing) is None  # it goes away
    far = np.array([ROCK, [0.0, 40.0]])
    assert hv.accel(Q_ON_ROCK, np.zeros(2), far, V_DOWN, A0, _nothing) is None  # 10 s are not enough to arrive
    beside = np.array([ROCK, [5.0, 4.5]])
    assert hv.accel(Q_ON_ROCK, np.zeros(2), beside, V_DOWN, A0, _nothing) is None  # it passes beside
    # out in the open (nothing near): the mover's own row pushes the follower away, no plan is needed
    free = _haven([2.0, 1.0], [False, True])
    assert free.accel(np.array([10.0, 2.0]), np.zeros(2), np.array([ROCK, [10.0, 4.5]]), V_DOWN, A0, _nothing) is None
    assert hv.count == 0 and free.count == 0


def test_among_equally_short_havens_the_one_along_the_nominal_is_taken() -> None:
    for sign in (1.0, -1.0):
        hv = _haven([2.0, 1.0], [False, True])
        hv.accel(Q_ON_ROCK, np.zeros(2), P0, V_DOWN, A0, lambda s=sign: np.array([s, 0.0]))
        assert hv.haven is not None and math.copysign(1.0, float(hv.haven[0])) == sign


def test_the_haven_is_held_until_the_pocket_has_passed_then_the_nominal_is_back() -> None:
    hv = _haven([2.0, 1.0], [False, True], horizon_s=6.0)
    dt, q, dq = 0.02, Q_ON_ROCK.copy(), np.zeros(2)
    p = P0.copy()
    held = []
    for k in range(3000):  # 60 s: the mover goes down through the rock's column and on
        acc = hv.accel(q, dq, p, V_DOWN, A0, _nothing)
        held.append(acc is not None)
        dq = dq + dt * (acc if acc is not None else -2.0 * dq)
        q = q + dt * dq
        p = p + dt * V_DOWN
        assert _clearance(q, p[1], 1.0) > 0.0  # the follower is never where the mover is
    first = held.index(True)  # planned once the mover is within the 6 s horizon (1.48 - 6 x 0.2 < buffer)
    assert 0 < first < 5 * 50 and all(held[first:first + 10 * CHECK_STEPS])
    assert not held[-1] and hv.count >= 1  # released once the mover is past


def test_back_from_a_haven_near_a_barrier_the_nominal_is_followed_at_the_speed_cap_only() -> None:
    hv = _haven([2.0, 1.0], [False, True])
    hv.returning = True  # as after a release (the pocket passed), the follower still on the rock
    fast = np.array([1.0, 0.0])  # five times v_cap along the rock, the nominal pushing on
    acc = hv.accel(Q_ON_ROCK, fast, np.array([ROCK, [30.0, 30.0]]), np.zeros((2, 2)), A0, lambda: np.array([5.0, 0.0]))
    assert acc is not None and float(acc @ fast) < 0.0  # braked toward v_cap, not pushed on
    slow = hv.accel(Q_ON_ROCK, np.zeros(2), np.array([ROCK, [30.0, 30.0]]), np.zeros((2, 2)), A0,
                    lambda: np.array([0.0, 5.0]))
    assert slow is not None and float(slow[1]) > 0.0  # at rest: the nominal's way (off the rock)
    for _ in range(CHECK_STEPS):  # clear of every barrier: the nominal as it is
        out = hv.accel(np.array([0.0, 10.0]), np.zeros(2), np.array([ROCK, [30.0, 30.0]]), np.zeros((2, 2)), A0,
                       _nothing)
    assert out is None and not hv.active


def test_a_wall_counts_as_the_other_side_of_a_pocket() -> None:
    wall = (0.0, 1.0, 10.0)  # y <= 10: a follower just under it, a mover rising toward it
    hv = _haven([1.5], [True], (wall,))
    q = np.array([0.0, 9.95])
    acc = hv.accel(q, np.zeros(2), np.array([[0.0, 6.0]]), np.array([[0.0, 0.3]]), np.zeros((1, 2)), _nothing)
    assert acc is not None and hv.haven is not None
    assert float(hv.haven[1]) <= 10.0 + 1e-12 and abs(float(hv.haven[0])) >= 1.0  # along the wall, out of the column
    end = np.array([0.0, 6.0 + 0.3 * 10.0])  # where the mover is at the horizon
    assert _clearance(hv.haven, end, 1.5) >= float(hv.buffer[0]) - 1e-9


def test_the_jerk_bound_makes_the_prediction_err_wide() -> None:
    # the mover passes 1.45 beside the follower: a plan only once its jerk (j tau^3 / 6 = 1.67 at 10 s)
    # could bring it over
    beside = np.array([ROCK, [2.45, 4.5]])
    assert _haven([2.0, 1.0], [False, True]).accel(Q_ON_ROCK, np.zeros(2), beside, V_DOWN, A0, _nothing) is None
    wide = _haven([2.0, 1.0], [False, True], jerk=0.01)
    assert wide.accel(Q_ON_ROCK, np.zeros(2), beside, V_DOWN, A0, _nothing) is not None


def test_the_horizon_is_the_time_to_cross_the_largest_mover_at_the_speed_cap() -> None:
    assert haven_horizon(np.array([2.0, 1.0]), np.array([False, True]), 0.2) == pytest.approx(10.0)
    assert haven_horizon(np.array([2.0, 5.0]), np.array([False, True]), 0.2) == pytest.approx(20.0)  # capped
    assert haven_horizon(np.array([2.0]), np.array([False]), 0.2) == 0.0


@settings(max_examples=150, deadline=None)
@given(st.floats(1.0, 3.0), st.floats(0.5, 2.0), st.floats(-1.0, 1.0), st.floats(0.05, 0.4),
       st.floats(-0.3, 0.3), st.floats(0.02, 0.3))
def test_the_planned_path_keeps_its_buffer_when_checked_densely(r_rock: float, r_mov: float, x_mov: float,
                                                               v_mov: float, drift: float, h0: float) -> None:
    """Independent of the planner's grid: the straight path at v_cap to the haven, then a stop, checked
    every 0.01 s against the exact (constant-velocity) obstacles, keeps every clearance above
    min(now, buffer) up to what the 0.25 s grid can miss (the relative motion in half a step)."""
    hv = _haven([r_rock, r_mov], [False, True])
    q = np.array([0.0, r_rock + h0])
    p = np.array([[0.0, 0.0], [x_mov, r_rock + h0 + r_mov + 1.0]])
    v = np.array([[0.0, 0.0], [drift, -v_mov]])
    hv.accel(q, np.zeros(2), p, v, A0, _nothing)
    if hv.haven is None:
        # no plan: either nothing threatens the point within the horizon, or no candidate is safe
        taus = np.arange(0.0, 10.0, 0.01)
        gap = np.hypot(q[0] - (p[1, 0] + v[1, 0] * taus), q[1] - (p[1, 1] + v[1, 1] * taus)) - r_mov
        assert gap.min() >= float(hv.buffer[1]) - (V_CAP + math.hypot(*v[1])) * TAU_STEP_S or hv.count == 0
        return
    gap = hv.haven - q
    L = float(np.hypot(*gap))
    floor = np.minimum([_clearance(q, p[0], r_rock), _clearance(q, p[1], r_mov)], hv.buffer)
    slack = (V_CAP + math.hypot(*v[1])) * TAU_STEP_S / 2.0
    for tau in np.arange(0.0, 10.0, 0.01):
        x = q + min(V_CAP * tau, L) * gap / L
        assert _clearance(x, p[0], r_rock) >= floor[0] - V_CAP * TAU_STEP_S / 2.0 - 1e-9
        assert _clearance(x, p[1] + v[1] * tau, r_mov) >= floor[1] - slack - 1e-9


def _gen(seed: int, **safety: object) -> object:
    text = generate_toml(seed, 120.0)
    sc = loads_scenario(text, f"gen-{seed:04d}")
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety))


@pytest.mark.slow
def test_generated_three_obstacle_pocket_is_safe_with_the_haven(tmp_path: Path) -> None:
    """gen-0035 (campaign): follower 3 held on rock1 while mover5 emerges from the rock beside it and
    mover4 comes down on it; 15 s later both ways out are shut.  With the haven it waits beside the
    rock until the pocket has passed; without it, it is pressed into all three."""
    on = run_inproc(_gen(35, haven=True)).summary  # type: ignore[arg-type]
    off = run_inproc(_gen(35, haven=False)).summary  # type: ignore[arg-type]
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0
    assert off["violations"] > 0


@pytest.mark.slow
def test_back_from_a_haven_a_point_mass_with_an_unknown_force_stays_safe(tmp_path: Path) -> None:
    """gen-0047: a point mass whose constant force is far from the nominal one (true (-1.81, 1.01),
    nominal 0): the haven's torque compensates with the adaptive estimate, and back from the haven
    the follower goes no faster than its margins cover (it had gone 2.3 units/s along rock2, to
    s = -0.022, when the nominal took over at once)."""
    on = run_inproc(_gen(47, haven=True)).summary  # type: ignore[arg-type]
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0
