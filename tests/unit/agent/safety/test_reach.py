"""Derived impossibility (agent/safety/reach.py): a closing ring is impossible, a ring with a gap is not."""

from __future__ import annotations

import numpy as np
import pytest

from agent.safety.reach import reachable_closure


def _ring(gap: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """12 discs (r = 2) on a circle of radius max(8 - 0.5 t, 0) around the origin: they overlap from t ~ 0.6 s
    and cover the origin from t = 12 s."""
    ts = np.arange(0.0, 30.0, 1.0)
    ang = 2 * np.pi * np.arange(12) / 12
    if gap:
        ang = ang[1:]  # one missing: an exit
    rad = np.maximum(8.0 - 0.5 * ts, 0.0)
    paths = np.stack([np.stack([rad * np.cos(a), rad * np.sin(a)], axis=1) for a in ang])
    return ts, paths, np.full(ang.size, 2.0), np.full(ang.size, 0.5)


def test_a_closing_ring_around_a_slow_follower_is_impossible() -> None:
    ts, paths, radii, speed = _ring(gap=False)
    # |dq| <= 0.01 t: it cannot reach the ring before the discs overlap enough to seal it
    hit = reachable_closure(np.zeros(2), paths, ts, radii, speed, np.zeros((0, 2)), np.zeros(0), accel_bound=0.01)
    assert hit is not None
    t, where = hit
    # the free disc inside the ring has radius 8 - 0.5 t - 2: gone at t = 12 (the cells' padding by the
    # obstacles' motion over a step: a little later)
    assert 12.0 <= t <= 15.0 and abs(where[0]) < 0.5 and abs(where[1]) < 0.5


def test_a_ring_with_an_exit_or_a_fast_follower_is_not_called_impossible() -> None:
    ts, paths, radii, speed = _ring(gap=True)
    none = (np.zeros((0, 2)), np.zeros(0))
    assert reachable_closure(np.zeros(2), paths, ts, radii, speed, *none, accel_bound=2.0) is None
    ts, paths, radii, speed = _ring(gap=False)
    # enough authority to leave between the discs before they overlap
    none = (np.zeros((0, 2)), np.zeros(0))
    assert reachable_closure(np.zeros(2), paths, ts, radii, speed, *none, accel_bound=2.0) is None


@pytest.mark.parametrize("b", [0.5, 5.0])
def test_a_half_plane_through_the_start_removes_the_far_side(b: float) -> None:
    """Without obstacles nothing closes, whatever the half-plane (the follower can always leave the grid)."""
    ts = np.arange(0.0, 5.0, 0.25)
    assert reachable_closure(np.zeros(2), np.zeros((0, ts.size, 2)), ts, np.zeros(0), np.zeros(0),
                             np.array([[1.0, 0.0]]), np.array([b]), accel_bound=1.0) is None
