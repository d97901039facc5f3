"""world.hold: a stale command is held only while no barrier is within the plant's reach.

Soundness is checked against the true plant: from every state the guard lets hold, the
world's own integrator (world.core.World) drives the plant with the torque held for one
more period and then the brake, and no clearance may reach zero.  The other
direction (it does brake when a barrier is close) and the world loop's use of it
(a stale command near a barrier gets the brake at the first missed period) follow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.barriers import distance_terms, geometry_of
from runtime.conf import RunOptions
from runtime.memory import MemoryHub
from runtime.node import Node
from wire.messages import CmdMsg, Header
from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.brake import Brake
from world.core import World
from world.hold import HoldGuard
from world.loop import WorldLoop

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def paper():
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    geom = geometry_of(sc)
    return sc, geom, HoldGuard(sc, geom)


_BRAKES: dict[int, Brake] = {}


def BRAKE(sc) -> Brake:  # noqa: N802 -- the world's brake of a scenario (cached: a grid over the box)
    if id(sc) not in _BRAKES:
        _BRAKES[id(sc)] = Brake(sc)
    return _BRAKES[id(sc)]


def static_obstacles(sc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The obstacles where they are at t = 0, standing still (the guard's own bound adds their accelerations)."""
    p = World(sc).obstacles.at_tick(0)[0].copy()
    return p, np.zeros_like(p), np.zeros_like(p)


def worst_clearance(sc, geom, q0, dq0, tau_hold, ob, hold_ticks: int, brake_s: float = 3.0) -> float:
    """Smallest clearance of follower 0 over: tau_hold for hold_ticks periods, then the brake (true plant)."""
    w = World(sc)
    w.q[0], w.dq[0] = q0, dq0
    lo = np.inf
    for k in range(hold_ticks + int(brake_s / w.dt)):
        lo = min(lo, float(distance_terms(w.q[0], w.dq[0], *ob, geom)[0].min()))
        tau = np.zeros_like(w.q)
        tau[0] = tau_hold if k < hold_ticks else BRAKE(sc).torque(w.q[0], w.dq[0], ob)
        w.advance(tau)
    return min(lo, float(distance_terms(w.q[0], w.dq[0], *ob, geom)[0].min()))


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_a_held_command_the_guard_allows_never_reaches_a_barrier(paper, data) -> None:
    sc, geom, guard = paper
    ob = static_obstacles(sc)
    j = data.draw(st.integers(0, len(sc.obstacle) - 1))
    ang = data.draw(st.floats(0, 2 * np.pi))
    gap = data.draw(st.floats(0.05, 6.0))
    n = np.array([np.cos(ang), np.sin(ang)])
    q0 = ob[0][j] + (sc.obstacle[j].radius + gap) * n
    speed = data.draw(st.floats(0.0, 25.0))
    heading = ang + np.pi + data.draw(st.floats(-1.2, 1.2))  # roughly at the obstacle: the cases that matter
    dq0 = speed * np.array([np.cos(heading), np.sin(heading)])
    tau = np.array([data.draw(st.floats(-1, 1)), data.draw(st.floats(-1, 1))]) * sc.control.tau_max
    if not guard.may_hold(q0, dq0, ob, tau):
        return
    # one more period of the held torque, then the brake (the guard is asked again every tick)
    assert worst_clearance(sc, geom, q0, dq0, tau, ob, 1) > 0.0


def test_it_brakes_near_a_barrier_and_holds_far_from_every_one(paper) -> None:
    sc, geom, guard = paper
    ob = static_obstacles(sc)
    r = sc.obstacle[0].radius
    toward = -np.array([1.0, 0.0])  # the plant sits on the +x side, moving at the obstacle
    near = ob[0][0] + np.array([r + 0.5, 0.0])
    push = 60.0 * toward
    assert not guard.may_hold(near, 5.0 * toward, ob, push)
    h, _, _, _ = distance_terms(near, 5.0 * toward, *ob, geom)
    assert h.min() > 0  # not yet violating: the brake comes before the barrier, not after
    # the reach grows with the approach speed, and a plant at rest far from everything may hold
    assert guard.reach(near, 8.0 * toward, ob, push)[0] > guard.reach(near, 2.0 * toward, ob, push)[0] > 0
    assert guard.reach(near, 2.0 * toward, ob, push)[0] > guard.reach(near, 2.0 * toward, ob, 0 * push)[0]
    assert guard.may_hold(np.array([40.0, 40.0]), np.zeros(2), ob, np.zeros(2))


def test_the_world_brakes_a_stale_command_near_a_barrier_at_the_first_missed_period(tmp_path) -> None:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    hub = MemoryHub()
    loop = WorldLoop(Node("world", "t", hub.bus("world")), sc, RunOptions(clock="realtime"), [], tmp_path)
    k = 50
    ob = tuple(a.copy() for a in loop.world.obstacles.at_tick(k))
    lp = loop.world.leaders.at_tick(k)[0].copy()
    r = sc.obstacle[0].radius
    loop.world.q[0] = ob[0][0] + np.array([r + 0.5, 0.0])
    loop.world.dq[0] = np.array([-5.0, 0.0])
    loop.world.q[1:] = np.array([40.0, 40.0])  # the others at rest, far from every barrier
    loop.world.dq[1:] = 0.0
    tau_push = [-60.0, 0.0]
    for i, fid in enumerate(sc.follower_ids):  # every command one period old: stale, but within the watchdog
        loop.cmds[fid] = CmdMsg(Header(f"agent-{fid}", 1, k - 1, 0.0), fid, tau_push if i == 0 else [0.0, 0.0],
                                "qp", [1.0] * len(loop.names), 0, 0, 0)
    dq_before = loop.world.dq[0].copy()
    loop.close_tick(k, lp, ob, exact=False)
    assert loop.hold_brakes == 1  # only follower 0 is near a barrier
    assert loop.sup.watchdog_ticks == 0
    # the brake, not the held push: the speed toward the obstacle fell
    assert loop.world.dq[0][0] > dq_before[0]


def test_plant_bounds_agree_with_the_margins_module(paper) -> None:
    """The world's lean sups equal agent.safety.margins.model_bounds' on the same box (an independent loop)."""
    from agent.safety.margins import model_bounds
    from plant.models import make_model
    from world.hold import plant_bounds

    sc, _, guard = paper
    model = make_model(sc.model.kind)
    box = np.asarray(sc.model.param_bounds, dtype=float)
    mb = model_bounds(model, box, np.asarray(sc.model.true_params)[None, :])
    got = plant_bounds(model, box)
    assert np.allclose(got, (mb.minv_max, mb.minv_min, mb.C2, mb.G0), rtol=1e-9, atol=1e-12)
    assert (guard.minv_max, guard.minv_min, guard.C2, guard.G0) == got


@pytest.mark.parametrize("clock, dropped", [("realtime", True), ("lockstep", False)])
def test_the_tick_stream_drops_rather_than_blocks_only_in_real_time(tmp_path, clock, dropped) -> None:
    """A paused subscriber must not hold the world's clock back (real time); lockstep loses nothing."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    bus = MemoryHub().bus("world")
    loop = WorldLoop(Node("world", "t", bus), sc, RunOptions(clock=clock), [], tmp_path)
    assert (loop.node.keys.tick in bus.dropping) is dropped
    assert not any("/ctl/" in k or "/report/" in k for k in bus.dropping)


def test_the_next_tick_says_which_torque_drove_each_plant(tmp_path) -> None:
    """The brake that replaced follower 0's stale push and the held zero commands of the others are
    what tick k + 1 reports as ``tau_held`` (the first tick reports none)."""
    from wire.codec import Codec
    from wire.messages import TickMsg

    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    hub = MemoryHub()
    got: list[bytes] = []
    hub.bus("agent").subscribe("corral/t/world/tick", lambda _key, data: got.append(data))
    loop = WorldLoop(Node("world", "t", hub.bus("world")), sc, RunOptions(clock="realtime"), [], tmp_path)
    codec = Codec()
    loop.publish_tick(0)
    assert codec.decode(got[-1], (TickMsg,), "tick").tau_held == []
    k = 50
    ob = tuple(a.copy() for a in loop.world.obstacles.at_tick(k))
    lp = loop.world.leaders.at_tick(k)[0].copy()
    loop.world.q[0] = ob[0][0] + np.array([sc.obstacle[0].radius + 0.5, 0.0])
    loop.world.dq[0] = np.array([-5.0, 0.0])
    loop.world.q[1:] = np.array([40.0, 40.0])
    loop.world.dq[1:] = 0.0
    for i, fid in enumerate(sc.follower_ids):
        loop.cmds[fid] = CmdMsg(Header(f"agent-{fid}", 1, k - 1, 0.0), fid, [-60.0, 0.0] if i == 0 else [0.0, 0.0],
                                "qp", [1.0] * len(loop.names), 0, 0, 0)
    q0, dq0 = loop.world.q[0].copy(), loop.world.dq[0].copy()
    loop.close_tick(k, lp, ob, exact=False)
    loop.publish_tick(k + 1)
    held = np.array(codec.decode(got[-1], (TickMsg,), "tick").tau_held)
    brake = Brake(sc).torque(q0, dq0, ob)  # the documented brake (the obstacles of the tick closed)
    assert np.array_equal(held[0], brake) and not np.array_equal(held[0], [-60.0, 0.0])
    assert np.array_equal(held[1:], np.zeros((len(sc.follower_ids) - 1, 2)))


def test_with_a_constant_force_the_brake_drifts_and_the_guard_holds_instead() -> None:
    """Point mass with an unknown constant force (G0 > 0): under -K dq the true plant does not stop,
    its velocity tends to -G / K (closed form for M = m I), so braking is not the safe side there."""
    from corral.generate import generate_toml
    from wire.scenario import loads_scenario

    sc = loads_scenario(generate_toml(1, 60.0), "gen-0001")
    assert sc.model.kind == "pointmass"
    geom = geometry_of(sc)
    guard = HoldGuard(sc, geom)
    assert guard.G0 > 0.0
    w = World(sc)
    w.dq[0] = 0.0
    horizon_s = 3.0
    for _ in range(int(round(horizon_s / w.dt))):
        tau = np.zeros_like(w.q)
        tau[0] = np.clip(-w.K * w.dq[0], -w.tau_max, w.tau_max)
        w.advance(tau)
    m, force = sc.model.true_params[0], np.array(sc.model.true_params[1:])
    expected = -force / sc.control.K * (1.0 - np.exp(-sc.control.K * horizon_s / m))
    assert np.allclose(w.dq[0], expected, rtol=1e-6, atol=1e-9)
    assert float(np.linalg.norm(w.dq[0])) > 0.9 * float(np.linalg.norm(force)) / sc.control.K
    # right at an obstacle, moving into it: the paper's guard would brake; this one holds
    ob = static_obstacles(sc)
    p0, r0 = ob[0][0], float(geom.radii[0])
    q = p0 + np.array([r0 + 0.01, 0.0])
    assert guard.may_hold(q, np.array([-0.5, 0.0]), ob, np.zeros(2))
