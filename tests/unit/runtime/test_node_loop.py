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


class _Recorder(NodeLoop):
    """A loop whose ``handle`` records what it was given (and a ``stop`` control message raises Stop)."""

    def __init__(self, node: Node) -> None:
        super().__init__(node)
        self.seen: list[str] = []

    def handle(self, tag: str, key: str, data: bytes) -> None:
        self.seen.append(data.decode())


def _recorder() -> tuple[_Recorder, object]:
    hub = MemoryHub()
    loop = _Recorder(Node("agent-1", "r", hub.bus("agent-1")))
    loop.node.inbound.subscribe("corral/r/x", "x")
    return loop, hub.bus("other").publisher("corral/r/x")


def test_wait_for_returns_at_once_when_done_and_handles_until_done() -> None:
    import threading
    import time

    loop, put = _recorder()
    assert loop.wait_for(lambda: True, 1.0, lambda: "never") == 0.0
    timer = threading.Timer(0.05, lambda: [put(b"a"), put(b"b")])
    timer.start()
    waited = loop.wait_for(lambda: "b" in loop.seen, 5.0, lambda: "no b")
    timer.join()
    assert loop.seen == ["a", "b"] and 0.03 < waited < 2.0
    t0 = time.monotonic()
    put(b"c")
    assert loop.wait_for(lambda: bool(loop.seen), 5.0, lambda: "x") == 0.0 and loop.seen == ["a", "b"]  # not drained
    assert time.monotonic() - t0 < 0.5


def test_wait_for_fails_after_its_bound_with_the_message_of_that_moment() -> None:
    import time

    import pytest

    from runtime.node import Stop

    loop, put = _recorder()
    state = {"n": 0}

    def done() -> bool:
        state["n"] += 1
        return False

    t0 = time.monotonic()
    with pytest.raises(Stop) as exc:
        loop.wait_for(done, 0.15, lambda: f"still waiting after {state['n']} checks", slice_s=0.01)
    elapsed = time.monotonic() - t0
    assert exc.value.code == 1 and exc.value.reason.startswith("still waiting after ")
    assert 0.15 <= elapsed < 1.0 and state["n"] >= 5  # bounded, and asked again after every slice
    assert loop.node.inbound.want_quiet is False


def test_wait_for_one_at_a_time_and_quiet_and_between() -> None:
    loop, put = _recorder()
    for b in (b"1", b"2", b"3"):
        put(b)
    loop.wait_for(lambda: bool(loop.seen), 1.0, lambda: "x", one_at_a_time=True)
    assert loop.seen == ["1"]  # the others are still queued: what `done` allows comes first
    flags, pings = [], []

    def between() -> float:
        flags.append(loop.node.inbound.want_quiet)
        pings.append(1)
        return 0.001

    loop.wait_for(lambda: len(pings) >= 3 and len(loop.seen) == 3, 1.0, lambda: "x", quiet=True, between=between)
    assert loop.seen == ["1", "2", "3"] and all(flags) and loop.node.inbound.want_quiet is False
