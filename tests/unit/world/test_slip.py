"""A world that misses its deadline slips its clock (simulated time pauses) and its ticks say so.

The alternative, a late world that replays the periods it missed in a burst, closes tick after tick
before any follower can answer, every command stale; under a loaded host it never gets back (a 60 s
soak: a world 14 s late, s < 0).
"""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import pytest

from runtime.conf import RunOptions
from runtime.memory import MemoryHub
from runtime.node import Node
from wire.codec import encode
from wire.messages import CmdMsg, Header, TickMsg
from wire.overrides import with_overrides
from wire.scenario import load_scenario
from world.loop import WorldLoop

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"
ANSWER_S = 0.004  # each follower answers a tick this long after it went out
BEHIND_S = 1.0  # the world starts this far behind its clock (50 periods at 50 Hz)


@pytest.fixture(scope="module")
def sc():
    return with_overrides(load_scenario(PAPER), filter="ob-cbf", duration_s=0.6)  # 30 ticks


def late_world(sc, stall_at: int | None = None) -> tuple[WorldLoop, list[TickMsg]]:  # noqa: ANN001
    """A realtime world started ``BEHIND_S`` in the past, with followers that answer every tick
    ``ANSWER_S`` after it was published; if ``stall_at``, the world also stalls 0.3 s before that
    tick.  Returns the loop after its last tick and the ticks it published."""
    hub = MemoryHub()
    node = Node("world", "t", hub.bus("world"))
    w = WorldLoop(node, sc, RunOptions(clock="realtime"), [], None)
    nb = len(w.names)
    pubs = {fid: hub.bus(f"agent-{fid}").publisher(node.keys.agent_cmd(fid)) for fid in sc.follower_ids}
    pending: list[tuple[float, int]] = []
    ticks: list[TickMsg] = []

    def on_tick(_key: str, data: bytes) -> None:
        try:
            tick = msgspec.msgpack.decode(data, type=TickMsg)
        except msgspec.DecodeError:
            return
        ticks.append(tick)
        pending.append((time.monotonic() + ANSWER_S, tick.hdr.seq))

    hub.bus("followers").subscribe(node.keys.tick, on_tick)
    real_drain = w.drain
    stalled = [False]

    def drain(timeout_s: float) -> None:  # the followers: answer whatever tick is due (on the loop's thread)
        if stall_at is not None and w.k == stall_at and not stalled[0]:
            stalled[0] = True
            time.sleep(0.3)  # the host took the world's core
        now = time.monotonic()
        while pending and pending[0][0] <= now:
            _, seq = pending.pop(0)
            for fid, put in pubs.items():
                put(encode(CmdMsg(Header(f"agent-{fid}", 1, seq, time.time()), fid, [0.0, 0.0], "nominal",
                                  [1.0] * nb, 0, 0, 0)))
        real_drain(min(timeout_s, 0.0005))

    w.drain = drain  # type: ignore[method-assign]
    w.run_realtime(time.time() - BEHIND_S)
    return w, ticks


def test_a_late_world_slips_once_and_its_followers_answer_in_time(sc) -> None:
    w, ticks = late_world(sc)
    m = len(sc.follower_ids)
    assert w.deadline_misses <= 2  # the start, then on time again (not 50 periods replayed)
    assert w.wall_clock is not None and BEHIND_S - 0.05 < w.wall_clock.slip_s < BEHIND_S + 0.5
    assert w.stale_cmds <= 2 * m  # the commands of tick 0 (none yet) and perhaps one more
    assert ticks[-1].slip_s == pytest.approx(w.wall_clock.slip_s)  # every node is told how far to move
    assert w.slip_max_s >= BEHIND_S - 0.05  # and the soak's stall check sees it
    assert w.schedule_tick() >= w.n + BEHIND_S / w.wall_clock.period_s - 2  # faults keep the schedule's time


def test_a_stall_mid_run_is_one_slip_and_the_ticks_stay_a_period_apart(sc) -> None:
    w, ticks = late_world(sc, stall_at=15)
    assert w.wall_clock is not None
    slips = sorted({round(t.slip_s, 3) for t in ticks})
    assert len(slips) == 2 and slips[1] - slips[0] >= 0.25  # the start's slip, then the 0.3 s stall's
    assert w.deadline_misses <= 3
    sent = [t.hdr.t_send for t in ticks if t.hdr.seq > 16]
    gaps = [b - a for a, b in zip(sent, sent[1:])]
    assert max(gaps) < 3 * w.wall_clock.period_s  # no burst after the stall, and no second stall
    assert min(gaps) > 0.5 * w.wall_clock.period_s
