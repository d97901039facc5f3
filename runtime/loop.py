"""The base of every process loop: drain the inbound queue, obey stop/abort, notice the world leave.

:class:`NodeLoop` is what the agent, leader and world loops have in common: a
:class:`~runtime.node.Node` (taken as an argument, so a test can pass one on a
:class:`~runtime.memory.MemoryHub`), the tick it is at, and the handling of the
run's control messages.  Subclasses implement :meth:`NodeLoop.handle` for their own
subscriptions.
"""

from __future__ import annotations

import gc
import logging
import resource
import threading
import time
from collections import Counter
from typing import Callable

from wire.messages import CtlMsg

from .clock import TickClock, drop_realtime_priority, pause_gc, set_realtime_priority
from .node import Node, Stop

__all__ = ["NodeLoop", "outcome", "WORLD_GONE_GRACE_S"]

log = logging.getLogger("runtime")

#: the loops of this process between enter_realtime and leave_realtime, and how many of them got
#: SCHED_FIFO: the policy and the collector are the process's, so the last loop to leave restores them
_REALTIME_LOCK = threading.Lock()
_realtime_loops = 0
_fifo_loops = 0

#: after the world's token vanished: how long a stop/abort queued behind it (on another subscription) may take
WORLD_GONE_GRACE_S = 1.0


class NodeLoop:
    """A process's loop on its node: ``drain`` dispatches to ``handle``; stop/abort raise :class:`Stop`."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.k = 0  # the tick this loop is at (reports, control messages)
        self._ru_start: resource.struct_rusage | None = None
        self.rt_priority = 0  # the SCHED_FIFO priority the loop got (0: the normal policy)
        self._fifo = False  # this loop asked for SCHED_FIFO and got it (enter_realtime .. leave_realtime)
        self._in_realtime = False
        #: codec rejections per block of 10 ticks (when, not only how many: ``corral soak`` attributes them)
        self.rejected_at: Counter[int] = Counter()
        #: realtime: the run's wall-clock schedule (tick k due at t0 + k P); None in lockstep
        self.wall_clock: TickClock | None = None
        node.codec.on_reject = self._on_reject

    def schedule_tick(self) -> int:
        """The tick the run's schedule is at now (realtime), else the loop's own tick.

        A loop that fell behind is at an earlier tick than its schedule; what happens to it (a
        rejection, a token gone) happened at the schedule's time, which is when ``corral soak``'s
        faults are applied: attributing it to the loop's own tick would put it before its cause.
        """
        if self.wall_clock is None:
            return self.k
        return max(0, self.wall_clock.schedule_tick())

    def enter_realtime(self, priority: int) -> None:
        """Before a realtime loop's first tick: the collector out of the loop (:func:`pause_gc`) and, if
        ``priority`` > 0, SCHED_FIFO for every thread when the process may have it (a warning if not)."""
        global _realtime_loops, _fifo_loops
        pause_gc()
        policy = set_realtime_priority(priority)
        self.rt_priority = priority if policy.startswith("SCHED_FIFO") else 0
        with _REALTIME_LOCK:
            _realtime_loops += 1
            self._fifo = self.rt_priority > 0
            _fifo_loops += self._fifo
            self._in_realtime = True

    def leave_realtime(self) -> None:
        """After a realtime loop's last tick: the normal policy again (if the loop had SCHED_FIFO) and the
        collector back on, so that the end-of-run work runs behind the loops still at their last ticks.

        Both are the whole process's: with several loops in one process (``--agents-per-process``) the
        last one to leave does it, not the first (the others are still at their last tick)."""
        global _realtime_loops, _fifo_loops
        with _REALTIME_LOCK:
            if not self._in_realtime:
                return
            self._in_realtime = False
            _realtime_loops -= 1
            _fifo_loops -= self._fifo
            if self._fifo and _fifo_loops == 0:
                drop_realtime_priority()
            self._fifo = False
            if _realtime_loops == 0:
                gc.enable()

    def _on_reject(self, _reason: str) -> None:
        k = self.schedule_tick()
        self.rejected_at[k - k % 10] += 1

    def handle(self, tag: str, key: str, data: bytes) -> None:
        """Dispatch one inbound sample (decoding happens here, on the loop thread)."""
        raise NotImplementedError

    def drain(self, timeout_s: float) -> None:
        """Handle everything queued, waiting up to ``timeout_s`` for the first item."""
        inb = self.node.inbound
        item = inb.get(timeout_s)
        while item is not None:
            self.handle(*item)
            item = inb.get(0)

    @property
    def loop_started(self) -> bool:
        """Whether the loop got past its start (``mark_loop_start``): the run is going."""
        return self._ru_start is not None

    def mark_loop_start(self) -> None:
        """Tick 0 is next: what the process uses from here on is the loop's (``loop_*`` in :meth:`process_stats`)."""
        self._ru_start = resource.getrusage(resource.RUSAGE_SELF)

    def process_stats(self) -> dict[str, float]:
        """This process's resource use (every thread): CPU seconds and voluntary / involuntary context
        switches in all and since :meth:`mark_loop_start`, peak RSS."""
        ru = resource.getrusage(resource.RUSAGE_SELF)
        out = {"cpu_s": ru.ru_utime + ru.ru_stime, "ctx_voluntary": float(ru.ru_nvcsw),
               "ctx_involuntary": float(ru.ru_nivcsw), "rss_max_mb": ru.ru_maxrss / 1024.0,
               "rt_priority": float(self.rt_priority)}
        if self._ru_start is not None:
            r0 = self._ru_start
            out["loop_cpu_s"] = out["cpu_s"] - (r0.ru_utime + r0.ru_stime)
            out["loop_ctx_voluntary"] = float(ru.ru_nvcsw - r0.ru_nvcsw)
            out["loop_ctx_involuntary"] = float(ru.ru_nivcsw - r0.ru_nivcsw)
        return out

    def wait_for(self, done: Callable[[], bool], timeout_s: float, failure: Callable[[], str],
                 slice_s: float = 0.05, quiet: bool = False, one_at_a_time: bool = False,
                 between: Callable[[], float] | None = None) -> float:
        """Handle inbound samples until ``done()``; :class:`Stop` (status 1, ``failure()``) if it is
        still not done after ``timeout_s``.  Returns the seconds waited (0 if done at once).

        Parameters
        ----------
        slice_s : float
            The longest one wait for a sample lasts before ``done`` is asked again.
        quiet : bool
            The awaited inputs are quiet subscriptions: poll them while waiting
            (:attr:`runtime.inbound.Inbound.want_quiet`).
        one_at_a_time : bool
            Handle one sample per slice, not all that are queued (a stop queued right behind the
            awaited sample must not pre-empt what ``done`` then allows).
        between : callable, optional
            Called before each slice (a handshake's pings); returns the slice to wait.
        """
        if done():
            return 0.0
        t0 = time.monotonic()
        inb = self.node.inbound
        was_quiet = inb.want_quiet
        inb.want_quiet = was_quiet or quiet
        try:
            while not done():
                wait_s = between() if between is not None else slice_s
                if one_at_a_time:
                    item = inb.get(wait_s)
                    if item is not None:
                        self.handle(*item)
                else:
                    self.drain(wait_s)
                if time.monotonic() - t0 > timeout_s and not done():
                    raise Stop(failure(), 1)
        finally:
            inb.want_quiet = was_quiet
        return time.monotonic() - t0

    def serve_until(self, deadline_mono: float) -> None:
        """Handle inbound samples as they come until the monotonic time ``deadline_mono``."""
        while (left := deadline_mono - time.monotonic()) > 0:
            self.drain(left)

    def handle_ctl(self, key: str, data: bytes) -> CtlMsg | None:
        """Decode a control message; ``stop``/``abort`` raise :class:`Stop` (exit status 0: the run ended)."""
        msg = self.node.codec.decode(data, CtlMsg, key)
        if msg is not None and msg.what in ("stop", "abort"):
            raise Stop(f"{msg.what} from {msg.hdr.sender}" + (f": {msg.reason}" if msg.reason else ""), 0)
        return msg

    def world_gone(self) -> None:
        """The world's token vanished: a stop/abort may still be queued behind it (another subscription);
        take it (:class:`Stop` 0).  If the token comes back within the grace (the world's session to the
        router dropped and reconnected: seen once in a 1 h soak at load 20), go on; else fail (:class:`Stop` 1).
        Everything else that arrives meanwhile is handled as usual."""
        t0 = time.monotonic()
        deadline = t0 + WORLD_GONE_GRACE_S
        while (left := deadline - time.monotonic()) > 0:
            item = self.node.inbound.get(left)
            if item is None:
                continue
            tag, key, data = item
            if tag == "ctl":
                self.handle_ctl(key, data)
            elif tag == "alive" and key.rsplit("/", 1)[-1] == "world":
                if data == b"+":
                    log.warning("%s: the world's liveliness token is back after %.3f s; going on",
                                self.node.proc, time.monotonic() - t0)
                    return
            else:
                self.handle(tag, key, data)
        raise Stop("the world's liveliness token is gone", 1)

    def is_world_gone(self, tag: str, key: str, data: bytes) -> bool:
        return tag == "alive" and data == b"-" and key.rsplit("/", 1)[-1] == "world"

    def linger_until_stop(self, timeout_s: float) -> bool:
        """After the last tick: keep serving (token alive) until the world says stop; True if it did.

        Others may still need this node's last messages, and the world must not see its token
        vanish before the stop.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            item = self.node.inbound.get(0.1)
            if item is None:
                continue
            tag, key, data = item
            if self.is_world_gone(tag, key, data):
                return False
            if tag == "ctl":
                try:
                    self.handle_ctl(key, data)
                except Stop:
                    return True
                continue
            self.handle(tag, key, data)
        log.warning("%s: no stop from the world within %.0f s after the last tick", self.node.proc, timeout_s)
        return False


def outcome(body: Callable[[], None]) -> tuple[str, str, int]:
    """Run a loop's ``body``: ``("ok", "", 0)``, or from the :class:`Stop` it raised
    ``("aborted", reason, 0)`` (the run was stopped: this node did its part) or ``("failed", reason, code)``."""
    try:
        body()
    except Stop as stop:
        return ("aborted" if stop.code == 0 else "failed"), stop.reason, stop.code
    return "ok", "", 0
