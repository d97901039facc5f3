"""agent.process.loop.AgentLoop on an in-memory bus: stale inputs, the world leaving, stop."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.process.loop import AgentLoop
from runtime.conf import RunOptions
from runtime.memory import MemoryHub
from runtime.node import Node, Stop
from wire.messages import TickMsg
from wire.overrides import with_overrides
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"


def setup(wait_s: float = 0.3) -> tuple[AgentLoop, Node, MemoryHub]:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf", duration_s=1.0)
    hub = MemoryHub()
    world = Node("world", "t", hub.bus("world"))
    world.declare_alive()
    node = Node("agent-1", "t", hub.bus("agent-1"))
    loop = AgentLoop(node, sc, 1, RunOptions(wait_timeout_s=wait_s))
    return loop, world, hub


def tick(world: Node, k: int, loop: AgentLoop) -> None:
    m, d = len(loop.sc.follower), loop.dof
    q = [list(f.q0) for f in loop.sc.follower]
    world.put(world.keys.tick, TickMsg(world.hdr(k), k * loop.dt, q, [[0.0] * d] * m, [[0.0] * d] * 6,
                                       [[0.0] * d] * 6, [[0.0] * d] * 6))


def test_lockstep_fails_loudly_naming_the_silent_in_neighbours() -> None:
    loop, world, _ = setup()
    tick(world, 0, loop)
    tick(world, 1, loop)
    with pytest.raises(Stop) as exc:
        loop._run_lockstep()
    msg = exc.value.reason
    assert exc.value.code == 1 and "tick 1" in msg and "no state from in-neighbour" in msg
    assert all(str(n) in msg for n in loop.inbox.neighbours)


def test_no_measurement_is_a_named_failure() -> None:
    loop, _, _ = setup()
    with pytest.raises(Stop) as exc:
        loop._run_lockstep()
    assert exc.value.code == 1 and "no measurement for tick 0" in exc.value.reason


def test_world_gone_fails_but_a_queued_stop_wins() -> None:
    loop, world, hub = setup()
    world.bus.close()  # the world's process vanished: its token goes
    with pytest.raises(Stop) as exc:
        loop.drain(1.0)
    assert exc.value.code == 1 and "liveliness token is gone" in exc.value.reason

    loop, world, hub = setup()
    world.bus.close()  # the token's disappearance overtakes the world's stop (another subscription)
    Node("world", "t", hub.bus("world-late")).ctl("stop")
    order = [key for key, _ in hub.log if key.endswith("/ctl/world")]
    assert order == ["corral/t/ctl/world"]  # only the stop; the token went before it (no put)
    with pytest.raises(Stop) as exc:
        loop.drain(1.0)
    assert exc.value.code == 0 and "stop from world" in exc.value.reason


def test_a_world_token_back_within_the_grace_is_not_a_failure() -> None:
    """The world's session to the router dropped and reconnected (its token gone, then back at once):
    the follower goes on; a token that stays gone still fails it."""
    loop, world, hub = setup()
    world.bus.close()
    back = hub.bus("world-reconnected")
    Node("world", "t", back).declare_alive()
    loop.drain(0.5)  # no Stop: the token came back within the grace
    back.close()  # and a disappearance that lasts still fails the follower
    with pytest.raises(Stop) as exc:
        loop.drain(2.0)
    assert exc.value.code == 1 and "liveliness token is gone" in exc.value.reason


def test_realtime_slots_spread_the_followers_over_the_middle_of_the_period() -> None:
    """Every follower has its own slot in [0.2, 0.7] P, all different, in follower order."""
    loop, _, _ = setup()
    sc = loop.sc
    period = 0.02
    slots = []
    for fid in sc.follower_ids:
        other = AgentLoop(Node(f"agent-{fid}", "t", MemoryHub().bus()), sc, fid, RunOptions())
        slots.append(other.phase_s(period))
    assert slots == sorted(slots) and len(set(slots)) == len(slots)
    assert abs(slots[0] - 0.2 * period) < 1e-15 and abs(slots[-1] - 0.7 * period) < 1e-15

