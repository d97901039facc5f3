"""Derived impossibility (agent/reach.py): a closing ring is impossible, a ring with a gap is not."""

from __future__ import annotations

import numpy as np
import pytest

from agent.reach import reachable_closure


def _ring(gap: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """12 discs (r = 1) on a circle of radius max(6 - 0.2 t, 0.5) around the origin: they touch from t ~ 10.7 s
    and cover the origin from t = 25 s."""
    ts = np.arange(0.0, 30.0, 0.25)
    ang = 2 * np.pi * np.arange(12) / 12
    if gap:
        ang = ang[1:]  # one missing: an exit
    rad = np.maximum(6.0 - 0.2 * ts, 0.5)
    paths = np.stack([np.stack([rad * np.cos(a), rad * np.sin(a)], axis=1) for a in ang])
    return ts, paths, np.ones(ang.size), np.full(ang.size, 0.2)


def test_a_closing_ring_around_a_slow_follower_is_impossible() -> None:
    ts, paths, radii, speed = _ring(gap=False)
    # |dq| <= 0.01 t: it cannot reach the ring (radius ~3 when the discs overlap enough to seal it) in time
    hit = reachable_closure(np.zeros(2), paths, ts, radii, speed, np.zeros((0, 2)), np.zeros(0), accel_bound=0.01)
    assert hit is not None
    t, where = hit
    # the free disc inside the ring has radius 6 - 0.2 t - 1: gone at t = 25 (the cells' padding: a little later)
    assert 24.0 <= t <= 28.0 and abs(where[0]) < 0.5 and abs(where[1]) < 0.5


def test_a_ring_with_an_exit_or_a_fast_follower_is_not_called_impossible() -> None:
    ts, paths, radii, speed = _ring(gap=True)
    assert reachable_closure(np.zeros(2), paths, ts, radii, speed, np.zeros((0, 2)), np.zeros(0), accel_bound=0.01) is None
    ts, paths, radii, speed = _ring(gap=False)
    # enough authority to leave between the discs before they touch (gaps of 1.1 at t = 0)
    assert reachable_closure(np.zeros(2), paths, ts, radii, speed, np.zeros((0, 2)), np.zeros(0), accel_bound=2.0) is None


@pytest.mark.parametrize("b", [0.5, -0.5])
def test_a_half_plane_through_the_start_removes_the_far_side(b: float) -> None:
    """Without obstacles nothing closes, whatever the half-plane (the follower can always leave the grid)."""
    ts = np.arange(0.0, 5.0, 0.25)
    assert reachable_closure(np.zeros(2), np.zeros((0, ts.size, 2)), ts, np.zeros(0), np.zeros(0),
                             np.array([[1.0, 0.0]]), np.array([b]), accel_bound=1.0) is None
