"""Deadlock detection and the tangential detour (agent/deadlock.py)."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from agent.deadlock import DETOUR_S, STALL_S, DeadlockEscape
from corral.inproc import run_inproc
from wire.scenario import load_scenario

DEADLOCK = Path(__file__).parent / "data" / "deadlock.toml"


def test_stall_for_the_stall_time_starts_a_detour_on_the_leaning_side() -> None:
    dt = 0.02
    esc = DeadlockEscape(dt, v_ref=0.2, n_obstacles=1)
    p = np.array([[0.0, 0.0]])
    q, dq, minv = np.array([-2.5, 0.0]), np.zeros(2), np.eye(2)
    tau_bar = np.array([1.0, 0.05])  # into the disc, leaning to +y
    for _ in range(int(round(STALL_S / dt)) - 1):
        esc.observe(q, dq, p, minv, tau_bar, np.zeros(2), 0)
    assert not esc.active  # not yet: 2 s are needed
    esc.observe(q, dq, p, minv, tau_bar, np.zeros(2), 0)
    assert esc.active and esc.k == 0
    bias = esc.bias(q, p, minv, tau_bar)
    e = q - p[0]
    assert abs(float(bias @ e)) < 1e-12  # tangential
    assert bias[1] > 0  # on the side the nominal leans to
    assert np.linalg.norm(bias) == np.linalg.norm(tau_bar)  # the nominal's own magnitude (M = I)
    # the detour ends once the obstacle's row no longer binds
    esc.observe(q, dq, p, minv, tau_bar, np.zeros(2), -1)
    assert not esc.active


def test_moving_or_unblocked_followers_are_not_deadlocked() -> None:
    esc = DeadlockEscape(0.02, v_ref=0.2, n_obstacles=1)
    p = np.array([[0.0, 0.0]])
    q, minv, tau_bar = np.array([-2.5, 0.0]), np.eye(2), np.array([1.0, 0.0])
    for _ in range(500):
        esc.observe(q, np.array([0.0, 0.2]), p, minv, tau_bar, np.zeros(2), 0)  # moving at v_ref
        esc.observe(q, np.zeros(2), p, minv, tau_bar, 0.9 * tau_bar, 0)  # not blocked
    assert esc.count == 0 and DETOUR_S > STALL_S


def test_detour_brings_the_follower_around_the_disc() -> None:
    """Fast closed loop: the target straight behind a disc.  Without the detour the follower stays
    on the near side (error ~ 16 at the end); with it, it goes around, and no barrier is violated."""
    sc = load_scenario(DEADLOCK)
    off = run_inproc(msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, deadlock=False))).summary
    on = run_inproc(sc).summary
    assert off["containment_error"]["final"] > 10.0
    assert on["containment_error"]["final"] < 1.0
    assert on["violations"] == 0
