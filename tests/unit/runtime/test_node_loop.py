"""runtime.loop.NodeLoop: when a rejection is counted (the loop's tick, or the schedule's in realtime)."""

from __future__ import annotations

from runtime.clock import TickClock
from runtime.loop import NodeLoop
from runtime.memory import MemoryHub
from runtime.node import Node


class FakeClocks:
    def __init__(self) -> None:
        self.wall, self.mono = 1000.0, 50.0


def _loop() -> NodeLoop:
    return NodeLoop(Node("world", "r", MemoryHub().bus("world")))


def test_lockstep_rejections_count_at_the_loops_own_tick() -> None:
    loop = _loop()
    loop.k = 123
    assert loop.schedule_tick() == 123
    loop.node.codec.on_reject("malformed")
    assert dict(loop.rejected_at) == {120: 1}


def test_a_realtime_loop_behind_its_schedule_counts_rejections_at_the_schedule_tick() -> None:
    c = FakeClocks()
    loop = _loop()
    # started at wall 1000 s with a 0.02 s period; now 7.31 s later on the monotonic clock
    loop.wall_clock = TickClock(1000.0, 0.02, wall=lambda: c.wall, mono=lambda: c.mono)
    c.mono += 7.31
    loop.k = 65  # the loop itself is 6 s behind
    assert loop.schedule_tick() == 365
    loop.node.codec.on_reject("schedule")
    loop.node.codec.on_reject("schedule")
    assert dict(loop.rejected_at) == {360: 2}
    c.mono = 40.0  # before the start (a rejection during start-up): tick 0, not a negative block
    assert loop.schedule_tick() == 0


def test_the_last_realtime_loop_of_a_process_restores_its_policy_and_collector(monkeypatch) -> None:
    """SCHED_FIFO and the collector are the process's, not a loop's: with two followers in one process
    (``--agents-per-process``) the first to finish must not take either from the other, still at its last
    tick.  The policy calls are faked (this test process must not run under SCHED_FIFO)."""
    import gc

    import runtime.loop as rt_loop

    calls: list[str] = []
    monkeypatch.setattr(rt_loop, "set_realtime_priority", lambda p: calls.append(f"fifo {p}") or f"SCHED_FIFO:{p}")
    monkeypatch.setattr(rt_loop, "drop_realtime_priority", lambda: calls.append("drop"))
    a, b = _loop(), _loop()
    try:
        a.enter_realtime(10)
        b.enter_realtime(10)
        assert not gc.isenabled() and calls == ["fifo 10", "fifo 10"]
        a.leave_realtime()
        assert not gc.isenabled() and calls == ["fifo 10", "fifo 10"]  # b is still in its loop
        a.leave_realtime()  # twice is once
        assert not gc.isenabled()
        b.leave_realtime()
        assert gc.isenabled() and calls == ["fifo 10", "fifo 10", "drop"]
        assert a.rt_priority == b.rt_priority == 10  # what the loops ran at: their reports say it
        c = _loop()  # a loop that did not get FIFO (priority 0) does not drop anything
        monkeypatch.setattr(rt_loop, "set_realtime_priority", lambda p: "SCHED_OTHER")
        c.enter_realtime(0)
        c.leave_realtime()
        assert gc.isenabled() and calls[-1] == "drop" and len(calls) == 3
    finally:
        gc.enable()
        gc.unfreeze()
