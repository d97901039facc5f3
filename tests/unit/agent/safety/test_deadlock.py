"""Deadlock detection and the tangential detour (agent/safety/deadlock.py)."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from agent.safety.deadlock import DETOUR_GAIN, DETOUR_S, STALL_S, DeadlockEscape
from corral.inproc import run_inproc
from wire.scenario import load_scenario

DEADLOCK = Path(__file__).resolve().parents[3] / "data" / "deadlock.toml"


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
    bias = esc.bias(q, dq, p, minv, tau_bar)
    e = q - p[0]
    assert abs(float(bias @ e)) < 1e-12  # tangential
    assert bias[1] > 0  # on the side the nominal leans to
    # at rest: towards the detour's speed (v_cap = v_ref here), within the nominal's own magnitude (M = I)
    assert np.isclose(np.linalg.norm(bias), min(DETOUR_GAIN * 0.2, np.linalg.norm(tau_bar)), rtol=1e-12)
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


def test_the_detour_goes_no_faster_than_the_margins_cover() -> None:
    """gen-0047: a detour at the nominal's full acceleration took a follower hugging a rock to 16 times the
    reference speed; the detour now steers the tangential speed to ``v_cap`` and brakes above it."""
    dt, v_cap = 0.02, 0.3
    esc = DeadlockEscape(dt, v_ref=0.2, n_obstacles=1, v_cap=v_cap)
    p = np.array([[0.0, 0.0]])
    q, minv = np.array([-2.5, 0.0]), np.diag([0.5, 0.5])
    tau_bar = np.array([150.0, 5.0])  # a strong push into the disc, leaning to +y
    for _ in range(int(round(STALL_S / dt))):
        esc.observe(q, np.zeros(2), p, minv, tau_bar, np.zeros(2), 0)
    assert esc.active
    t = np.array([0.0, 1.0])  # the tangent on the leaning side at q
    acc = lambda speed: float(t @ (minv @ esc.bias(q, speed * t, p, minv, tau_bar)))  # noqa: E731
    assert np.isclose(acc(0.0), DETOUR_GAIN * v_cap)  # not the nominal's 75 units/s^2
    assert abs(acc(v_cap)) < 1e-12  # at the cap: no push
    assert acc(2.0 * v_cap) < 0.0  # above it: slowed down
    # integrated: the tangential speed settles at the cap and never overshoots it
    v = 0.0
    for _ in range(500):
        v += dt * acc(v)
        assert v <= v_cap + 1e-12
    assert abs(v - v_cap) < 1e-3
    # and the push never exceeds the nominal's own acceleration
    weak = np.array([0.01, 0.001])
    assert np.linalg.norm(minv @ esc.bias(q, np.zeros(2), p, minv, weak)) <= np.linalg.norm(minv @ weak) * (1 + 1e-12)
