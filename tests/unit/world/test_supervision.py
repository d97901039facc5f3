"""world.supervision: readiness, the brake of a lost follower, the realtime command watchdog."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.memory import MemoryHub
from runtime.node import Node, Stop
from wire.codec import Codec
from wire.messages import CmdMsg, CtlMsg, Header
from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.supervision import ABORTED_LOST, CMD_TIMEOUT_TICKS, Supervision

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture()
def sup() -> tuple[Supervision, MemoryHub]:
    hub = MemoryHub()
    node = Node("world", "t", hub.bus("world"))
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    return Supervision(node, sc, ["agent-1", "leaders"], ["recorder"]), hub


def cmd(fid: int, seq: int) -> CmdMsg:
    return CmdMsg(Header(f"agent-{fid}", 1, seq, 0.0), fid, [0.0, 0.0], "nominal", [], 0, 0, 0)


def test_ready_needs_token_ready_and_the_alive_only_ones(sup) -> None:
    s, _ = sup
    assert s.missing() == ["agent-1", "leaders", "recorder"]
    s.on_liveliness("corral/t/alive/agent-1", b"+", 0)
    s.on_ready("agent-1")
    s.on_liveliness("corral/t/alive/leaders", b"+", 0)
    assert not s.all_ready() and s.missing() == ["leaders", "recorder"]
    s.on_ready("leaders")
    assert s.missing() == ["recorder"]
    s.on_liveliness("corral/t/alive/recorder", b"+", 0)
    assert s.all_ready()


def test_watchdog_brakes_a_silent_follower_only_in_realtime(sup) -> None:
    s, _ = sup
    k = 100
    fresh, old = cmd(1, k - CMD_TIMEOUT_TICKS), cmd(1, k - CMD_TIMEOUT_TICKS - 1)
    assert s.override(1, fresh, k, exact=False) is None
    assert s.override(1, old, k, exact=False) == "watchdog"
    assert s.override(1, None, k, exact=False) == "watchdog"
    assert s.override(1, old, k, exact=True) is None  # lockstep waited for it: never too old
    assert s.watchdog_ticks == 2


def test_lost_follower_is_braked_announced_once_and_lockstep_aborts(sup) -> None:
    s, hub = sup
    s.on_liveliness("corral/t/alive/agent-1", b"+", 0)
    s.check_lockstep(5)  # nobody lost: nothing happens
    s.on_liveliness("corral/t/alive/agent-1", b"-", 7)
    assert s.dead == {1: 7}
    assert s.override(1, cmd(1, 7), 7, exact=True) == "lost"
    assert s.override(1, cmd(1, 8), 8, exact=True) == "lost"
    codec = Codec()
    lost = [m for key, data in hub.log if (m := codec.decode(data, CtlMsg, key)) is not None and m.what == "lost"]
    assert len(lost) == 1 and lost[0].value == 1
    with pytest.raises(Stop) as exc:
        s.check_lockstep(8)
    assert exc.value.code == ABORTED_LOST and "agent-1" in exc.value.reason
    c = s.control
    q = np.array([40.0, 1.0])
    # the box centre's inertia, written out (planar2, theta = (a1, a2, a3)): M = [[a1 + 2 a2 c, a3 + a2 c], [a3 + a2 c, a3]]
    a1, a2, a3 = np.asarray(with_overrides(load_scenario(PAPER), filter="ob-cbf").model.param_bounds, dtype=float).mean(axis=1)
    cs = np.cos(q[1])
    Mhat = np.array([[a1 + 2 * a2 * cs, a3 + a2 * cs], [a3 + a2 * cs, a3]])
    slow = np.array([0.3, -0.1])
    assert np.allclose(s.brake(q, slow), -c.K * Mhat @ slow, rtol=1e-12)  # linear below saturation
    fast = np.array([3.0, -1000.0])
    tau = s.brake(q, fast)
    assert np.isclose(np.abs(tau).max(), c.tau_max)  # scaled into the actuator box as a whole ...
    assert np.allclose(tau / np.linalg.norm(tau), -(Mhat @ fast) / np.linalg.norm(Mhat @ fast))  # ... not turned


def test_tokens_leaving_after_the_stop_are_not_losses(sup) -> None:
    s, _ = sup
    s.finished = True
    s.on_liveliness("corral/t/alive/agent-1", b"-", 9)
    assert s.dead == {} and s.override(1, cmd(1, 9), 9, exact=True) is None


def test_the_timeline_notes_the_schedule_tick_next_to_the_worlds_own(sup) -> None:
    s, _ = sup
    s.on_liveliness("corral/t/alive/agent-1", b"+", 0)
    s.on_liveliness("corral/t/alive/agent-1", b"", 40)  # lockstep (no schedule): the world's tick twice
    s.wall_tick = lambda: 540  # realtime, the world 500 ticks behind its clock
    assert s.on_rejoin(1, 41, True)
    assert s.timeline == [[40, "lost", "agent-1", 40], [41, "rejoined", "agent-1", 540]]
