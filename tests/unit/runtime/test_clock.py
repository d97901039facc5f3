"""runtime.clock: absolute deadlines on the monotonic clock, garbage collection in the slack."""

from __future__ import annotations

import gc
import time

from runtime.clock import GC_SLACK_S, TickClock, collect_in_slack, pause_gc, set_realtime_priority


class FakeClocks:
    def __init__(self, wall: float, mono: float) -> None:
        self.w, self.m = wall, mono

    def wall(self) -> float:
        return self.w

    def mono(self) -> float:
        return self.m


def test_deadlines_are_absolute_and_immune_to_wall_clock_steps() -> None:
    c = FakeClocks(wall=1000.0, mono=5.0)
    clock = TickClock(t0_wall=1000.5, period_s=0.02, wall=c.wall, mono=c.mono)
    assert clock.deadline(0) == 5.5 and abs(clock.deadline(100) - 7.5) < 1e-12
    c.w += 3600.0  # an NTP step of the wall clock after the start changes nothing
    c.m = 5.5 + 0.02 * 10 + 0.001
    assert abs(clock.late_s(10) - 0.001) < 1e-12
    assert clock.tick_now() == 10
    assert clock.late_s(11) < 0


def test_a_slip_moves_every_later_deadline_and_not_the_schedule() -> None:
    c = FakeClocks(wall=1000.0, mono=5.0)
    clock = TickClock(t0_wall=1000.0, period_s=0.02, wall=c.wall, mono=c.mono)
    c.m = 5.0 + 0.02 * 50 + 0.3  # tick 50 is 0.3 s late
    clock.slip(clock.late_s(50))
    assert abs(clock.late_s(50)) < 1e-12 and abs(clock.deadline(51) - (c.m + 0.02)) < 1e-12
    assert abs(clock.slip_s - 0.3) < 1e-12
    c.m += 0.005
    assert clock.tick_now() == 50 and clock.schedule_tick() == 65  # the soak's schedule kept its own time
    clock.slip(-1.0)  # early is no slip
    assert abs(clock.slip_s - 0.3) < 1e-12


def test_a_follower_takes_the_worlds_total_slip_and_never_moves_back() -> None:
    c = FakeClocks(wall=1000.0, mono=5.0)
    world = TickClock(t0_wall=1000.0, period_s=0.02, wall=c.wall, mono=c.mono)
    other = TickClock(t0_wall=1000.0, period_s=0.02, wall=c.wall, mono=c.mono)
    c.m = 6.5
    world.slip(world.late_s(40))
    assert other.follow(world.slip_s) and other.deadline(77) == world.deadline(77)
    assert not other.follow(world.slip_s)  # the same total again: nothing moves
    assert not other.follow(0.1) and not other.follow(float("nan"))  # an older tick's, or garbage
    assert other.deadline(77) == world.deadline(77)


def test_collect_only_with_slack() -> None:
    pause_gc()
    try:
        assert not gc.isenabled()
        assert not collect_in_slack(time.monotonic() + 10 * GC_SLACK_S)  # nothing young to collect yet
        garbage = [[i] for i in range(2 * gc.get_threshold()[0])]  # container objects: the young count grows
        assert gc.get_count()[0] >= gc.get_threshold()[0]
        assert not collect_in_slack(time.monotonic() + 0.1 * GC_SLACK_S)  # full, but no slack
        assert collect_in_slack(time.monotonic() + 10 * GC_SLACK_S)
        assert gc.get_count()[0] < gc.get_threshold()[0]
        del garbage
    finally:
        gc.enable()
        gc.unfreeze()


def test_realtime_priority_zero_leaves_the_policy() -> None:
    assert set_realtime_priority(0) == "SCHED_OTHER"


def test_realtime_priority_covers_every_thread_or_none() -> None:
    import os
    import threading

    stop = threading.Event()
    worker = threading.Thread(target=stop.wait)
    worker.start()
    try:
        got = set_realtime_priority(3)
        tids = [int(t) for t in os.listdir("/proc/self/task")]
        policies = {os.sched_getscheduler(t) for t in tids}
        if got.startswith("SCHED_FIFO"):  # allowed here (root): every thread, the worker's too
            assert got == "SCHED_FIFO:3" and policies == {os.SCHED_FIFO}
            assert {os.sched_getparam(t).sched_priority for t in tids} == {3}
        else:  # not allowed: a warning, and nothing changed
            assert got == "SCHED_OTHER" and os.SCHED_FIFO not in policies
    finally:
        for t in os.listdir("/proc/self/task"):
            try:
                os.sched_setscheduler(int(t), os.SCHED_OTHER, os.sched_param(0))
            except (ProcessLookupError, PermissionError):
                pass
        stop.set()
        worker.join()
