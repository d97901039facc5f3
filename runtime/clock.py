"""A node's real-time clock: absolute deadlines ``t0 + k P`` on the monotonic clock, and the
process hygiene a fixed-rate loop needs (the collector out of the loop, an optional RT policy).

The run's start ``t0`` is a wall-clock time (the world sends it with ``start``, every
process shares it); each node converts it once to its own monotonic clock, so a wall
clock step (NTP) during the run cannot move a deadline, and deadlines never drift:
tick k's is computed from k, not from the previous wake-up.
"""

from __future__ import annotations

import gc
import logging
import os
import time
from typing import Callable

__all__ = ["TickClock", "pause_gc", "collect_in_slack", "set_realtime_priority", "GC_SLACK_S"]

log = logging.getLogger("runtime")

#: a young-generation collection costs well under this; only collect when at least this much is left
GC_SLACK_S = 0.003


class TickClock:
    """Deadlines of a fixed-rate loop that started at wall time ``t0_wall`` with period ``period_s``.

    ``wall`` and ``mono`` are the clocks (injected in tests).
    """

    def __init__(self, t0_wall: float, period_s: float, wall: Callable[[], float] = time.time,
                 mono: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self.mono = mono
        self.t0_mono = mono() + (t0_wall - wall())
        self.slip_s = 0.0  # how far the run's clock has slipped behind ``t0_wall + k P`` (see ``slip``)

    def slip(self, late_s: float) -> None:
        """The world's clock: move every deadline from now on ``late_s`` later (the simulator paused).

        A world that cannot integrate in real time for a while (a host that took its core) does not
        replay the periods it missed in a burst no controller could answer: simulated time pauses,
        as in a simulator running below real-time factor 1, and the ticks go on a period apart from
        now.  The total goes out with every tick (``TickMsg.slip_s``) and the other nodes ``follow``.
        """
        if late_s > 0:
            self.t0_mono += late_s
            self.slip_s += late_s

    def follow(self, slip_s: float) -> bool:
        """Another node's clock: take the world's total slip (the newest tick's); True if it moved."""
        if not slip_s > self.slip_s:  # also false for NaN: a clock never moves back
            return False
        self.t0_mono += slip_s - self.slip_s
        self.slip_s = slip_s
        return True

    def deadline(self, k: int) -> float:
        """Monotonic time at which tick ``k`` is due."""
        return self.t0_mono + k * self.period_s

    def late_s(self, k: int) -> float:
        """How late it is now for tick ``k`` (negative: early)."""
        return self.mono() - self.deadline(k)

    def tick_now(self) -> int:
        """The last tick whose deadline has passed."""
        return int((self.mono() - self.t0_mono) // self.period_s)

    def schedule_tick(self) -> int:
        """The last tick of the run's wall-clock schedule (``t0_wall + k P``, no slip) that has passed:
        the time base of ``corral soak``'s faults."""
        return int((self.mono() - (self.t0_mono - self.slip_s)) // self.period_s)


def pause_gc() -> None:
    """Move everything allocated during start-up out of the collector's way (``gc.freeze``) and
    stop automatic collections: the loop collects the young generation itself, in its slack."""
    gc.collect()
    gc.freeze()
    gc.disable()


def collect_in_slack(deadline_mono: float) -> bool:
    """Collect the young generation if it is as full as the collector's own trigger (``gc.get_threshold()[0]``
    allocations) and at least :data:`GC_SLACK_S` remain before ``deadline_mono``.

    Collecting every period instead costs a collection per tick for a few hundred objects; waiting for
    the threshold keeps the young generation as small as automatic collection would, in the slack.
    """
    if gc.get_count()[0] < gc.get_threshold()[0] or deadline_mono - time.monotonic() < GC_SLACK_S:
        return False
    gc.collect(0)
    return True


def drop_realtime_priority() -> None:
    """Every thread of the process back to the normal policy (``SCHED_OTHER``), after a realtime loop.

    What a process does after its last tick (its report, the collector catching up, closing its
    session) is not periodic work: under SCHED_FIFO it ran ahead of the followers whose slots come
    later in the same period, and made them miss their last tick (docs/transport.md, "Clocks").
    """
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except (AttributeError, PermissionError, OSError) as exc:  # pragma: no cover - a system without the call
        log.warning("could not leave SCHED_FIFO (%s)", exc)


def set_realtime_priority(priority: int) -> str:
    """Ask for ``SCHED_FIFO`` at ``priority`` (0: leave the policy alone); returns what the process got.

    Never fails: without the privilege (or on a system without the call) it logs a warning and
    the loop runs under the normal policy.
    """
    if priority <= 0:
        return "SCHED_OTHER"
    try:
        # every thread of the process, not only the caller (Linux applies the policy per thread): the bus's
        # receive threads hand the loop its inputs and must not wait behind other processes' loops
        tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except (AttributeError, PermissionError, OSError) as exc:
        log.warning("SCHED_FIFO %d not granted (%s): running under the normal policy", priority, exc)
        return "SCHED_OTHER"
    log.info("SCHED_FIFO %d for %d threads", priority, len(tids))
    return f"SCHED_FIFO:{priority}"
