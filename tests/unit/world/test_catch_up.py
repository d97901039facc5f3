"""A world behind its clock catches up at its followers' pace, not by closing ticks nobody could answer."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import pytest

from corral.runtime.conf import RunOptions
from corral.runtime.memory import MemoryHub
from corral.runtime.node import Node
from wire.codec import encode
from wire.messages import CmdMsg, Header, TickMsg
from wire.overrides import with_overrides
from wire.scenario import load_scenario
from world import loop as world_loop
from world.loop import WorldLoop

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"
ANSWER_S = 0.004  # each follower answers a tick this long after it went out


@pytest.fixture(scope="module")
def sc():
    return with_overrides(load_scenario(PAPER), duration_s=0.6)  # 30 ticks


def late_world(sc, share: float, monkeypatch) -> WorldLoop:  # noqa: ANN001
    """A realtime world started 1 s in the past (50 periods behind) with followers that answer every
    tick ``ANSWER_S`` after it was published; returns the loop after its last tick."""
    monkeypatch.setattr(world_loop, "CATCH_UP_SHARE", share)
    hub = MemoryHub()
    node = Node("world", "t", hub.bus("world"))
    w = WorldLoop(node, sc, RunOptions(clock="realtime"), [], None)
    nb = len(w.names)
    pubs = {fid: hub.bus(f"agent-{fid}").publisher(node.keys.agent_cmd(fid)) for fid in sc.follower_ids}
    pending: list[tuple[float, int]] = []

    def on_tick(_key: str, data: bytes) -> None:
        try:
            tick = msgspec.msgpack.decode(data, type=TickMsg)
        except msgspec.DecodeError:
            return
        pending.append((time.monotonic() + ANSWER_S, tick.hdr.seq))

    hub.bus("followers").subscribe(node.keys.tick, on_tick)
    real_drain = w.drain

    def drain(timeout_s: float) -> None:  # the followers: answer whatever tick is due (on the loop's thread)
        now = time.monotonic()
        while pending and pending[0][0] <= now:
            _, seq = pending.pop(0)
            for fid, put in pubs.items():
                put(encode(CmdMsg(Header(f"agent-{fid}", 1, seq, time.time()), fid, [0.0, 0.0], "nominal",
                                  [1.0] * nb, 0, 0, 0)))
        real_drain(min(timeout_s, 0.0005))

    w.drain = drain  # type: ignore[method-assign]
    w.run_realtime(time.time() - 1.0)
    return w


def test_a_late_world_waits_for_its_followers_answers(sc, monkeypatch) -> None:
    w = late_world(sc, 0.5, monkeypatch)
    m = len(sc.follower_ids)
    assert w.catch_up_waits >= 25  # every late tick but the first few was held open
    assert w.stale_cmds <= 2 * m  # the commands of tick 0 (none yet) and perhaps one more
    assert w.deadline_misses >= 25  # it was behind: counted, not hidden


def test_without_the_wait_a_late_world_holds_stale_commands(sc, monkeypatch) -> None:
    w = late_world(sc, 0.0, monkeypatch)  # the control: close each tick as soon as it is published
    m = len(sc.follower_ids)
    assert w.catch_up_waits == 0
    assert w.stale_cmds >= 20 * m  # nearly every follower-tick was closed before its answer came
