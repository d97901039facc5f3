"""Pinches (agent/safety/pinch.py): which gap closes, which way out, and a closed loop that needs it."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.safety.pinch import PinchEscape
from corral.generate import generate_toml
from corral.inproc import run_inproc
from wire.scenario import loads_scenario


def _escape(radii: list[float], moving: list[bool], walls: list[tuple[float, float, float]] = (),  # type: ignore[assignment]
            so: float = 0.05, horizon_s: float = 4.0) -> PinchEscape:
    n = len(radii) + len(walls)
    return PinchEscape(np.array(radii), np.array(moving), list(walls), np.full(n, so), np.full(len(radii), horizon_s),
                       v_cap=0.3, a_max=1.0)


def _clearances(q: np.ndarray, p: np.ndarray, radii: list[float], walls: list[tuple[float, float, float]]) -> list[float]:
    out = [float(np.linalg.norm(q - p[j])) - r for j, r in enumerate(radii)]
    return out + [bu - ux * float(q[0]) - uy * float(q[1]) for ux, uy, bu in walls]


def test_a_mover_closing_on_a_rock_is_a_pinch_left_away_from_the_line_of_centres() -> None:
    # rock at the origin (r 2), mover above (r 2) coming down at 0.2; follower in the gap, a bit to +x
    esc = _escape([2.0, 2.0], [False, True])
    p, v = np.array([[0.0, 0.0], [0.0, 4.6]]), np.array([[0.0, 0.0], [0.0, -0.2]])
    q = np.array([0.3, 2.25])
    found = esc.find(q, p, v)
    assert found is not None and found[:2] == (1, 0)
    acc = esc.accel(q, np.zeros(2), p, v)
    assert acc is not None and acc[0] > 0.0  # toward +x, where the follower already is
    axis = (q - p[1]) / np.linalg.norm(q - p[1]) - (q - p[0]) / np.linalg.norm(q - p[0])
    assert abs(float(acc @ axis)) < 1e-12 * float(np.linalg.norm(acc)) + 1e-15  # along the gap, not across it
    assert float(np.linalg.norm(acc)) == pytest.approx(min(2.0 * 0.3, 1.0))  # toward v_cap, within a_max


def test_no_pinch_when_the_mover_leaves_is_far_or_on_the_same_side() -> None:
    esc = _escape([2.0, 2.0], [False, True])
    q = np.array([0.3, 2.25])
    p = np.array([[0.0, 0.0], [0.0, 4.6]])
    assert esc.find(q, p, np.array([[0.0, 0.0], [0.0, 0.2]])) is None  # moving away
    assert esc.accel(q, np.zeros(2), p, np.array([[0.0, 0.0], [0.0, 0.0]])) is None  # not moving now
    assert esc.find(q, np.array([[0.0, 0.0], [0.0, 30.0]]), np.array([[0.0, 0.0], [0.0, -0.2]])) is None  # far
    # both obstacles below the follower: it is not between them
    assert esc.find(np.array([0.0, 2.5]), np.array([[-1.5, 0.0], [1.5, 0.0]]), np.array([[0.0, 0.0], [0.0, 0.3]])) is None


def test_a_mover_pressing_toward_a_wall_sends_the_follower_along_the_wall() -> None:
    wall = (0.0, 1.0, 10.0)  # y <= 10
    esc = _escape([3.0], [True], [wall])
    q, p, v = np.array([-0.5, 9.6]), np.array([[0.0, 6.0]]), np.array([[0.05, 0.3]])
    acc = esc.accel(q, np.zeros(2), p, v)
    assert acc is not None
    assert acc[0] < 0.0 and abs(acc[1]) < 0.1 * abs(acc[0])  # along the wall, on the follower's side of the mover
    e = 1e-6 * acc / np.linalg.norm(acc)
    grow = np.subtract(_clearances(q + e, p, [3.0], [wall]), _clearances(q, p, [3.0], [wall]))
    assert grow.min() > 0.0 and grow[0] == pytest.approx(grow[1], rel=1e-4)  # both clearances, at one rate


def test_on_the_line_of_centres_the_follower_goes_where_the_closing_point_is_not_heading() -> None:
    esc = _escape([2.0, 2.0], [False, True])
    p, v = np.array([[0.0, 0.0], [0.0, 4.6]]), np.array([[0.0, 0.0], [0.1, -0.2]])
    acc = esc.accel(np.array([0.0, 2.25]), np.zeros(2), p, v)
    assert acc is not None and acc[0] < 0.0  # the mover drifts to +x: out to -x


def test_the_side_is_kept_while_the_same_pair_stays_pinched() -> None:
    esc = _escape([2.0, 2.0], [False, True])
    p, v = np.array([[0.0, 0.0], [0.0, 4.6]]), np.array([[0.0, 0.0], [0.0, -0.2]])
    first = esc.accel(np.array([0.05, 2.25]), np.zeros(2), p, v)
    again = esc.accel(np.array([-0.05, 2.25]), np.zeros(2), p, v)  # crossed the line: no flip
    assert first is not None and again is not None and first[0] > 0.0 and again[0] > 0.0 and esc.count == 1


@settings(max_examples=200, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.5, 3.0), st.floats(0.5, 3.0),
       st.floats(0.0, 2 * math.pi), st.floats(0.05, 0.6))
def test_the_escape_widens_the_gap_at_the_follower(x: float, y: float, r1: float, r2: float, ang: float,
                                                   speed: float) -> None:
    """Independent of the formula: by finite differences along the escape, neither clearance shrinks."""
    esc = _escape([r1, r2], [False, True], so=0.5, horizon_s=10.0)
    q = np.array([x, y])
    p = np.array([[x + (r1 + 0.1) * math.cos(ang), y + (r1 + 0.1) * math.sin(ang)],
                  [x - (r2 + 0.15) * math.cos(ang) + 0.3 * math.sin(ang), y - (r2 + 0.15) * math.sin(ang) - 0.3 * math.cos(ang)]])
    v = np.array([[0.0, 0.0], speed * (q - p[1]) / np.linalg.norm(q - p[1])])
    acc = esc.accel(q, np.zeros(2), p, v)
    assert acc is not None
    e = 1e-6 * acc / np.linalg.norm(acc)
    grow = np.subtract(_clearances(q + e, p, [r1, r2], []), _clearances(q, p, [r1, r2], []))
    assert grow.min() >= -1e-12


def _gen(seed: int, **safety: object) -> object:
    text = generate_toml(seed, 120.0)
    sc = loads_scenario(text, f"gen-{seed:04d}")
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety))


@pytest.mark.slow
def test_generated_squeeze_between_two_obstacles_is_safe_with_the_pinch_escape(tmp_path: Path) -> None:
    """gen-0014 (campaign): follower 3 between the static gap6 and mover2 rising past it (0.21 of
    free gap at its narrowest, under the two standoffs): without the escape it is held there and
    pressed into gap6; with it, it leaves along the gap."""
    on = run_inproc(_gen(14)).summary  # type: ignore[arg-type]
    off = run_inproc(_gen(14, pinch=False)).summary  # type: ignore[arg-type]
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0
    assert off["min_s"]["overall"] < on["min_s"]["overall"]
