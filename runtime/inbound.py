"""A node's inbound side: every subscription merged into one queue for the node's loop.

Two kinds of subscription.  A waking one: the bus calls a callback on its own thread,
which only appends ``(tag, key, payload bytes)`` to a queue the loop blocks on (control
messages, liveliness, inputs a loop waits for with nothing else to do).  A quiet one: the
samples wait in a ring on the bus side and the loop polls them when it reads its inputs
(no thread hand-over per sample).  Either way the node's main loop does the decoding and
all the work -- no corral state is ever touched off the main thread.
"""

from __future__ import annotations

import collections
import queue
import time
from typing import Any

from .bus import Bus, Polled

__all__ = ["Inbound", "Item"]

#: samples a quiet subscription holds before the oldest is dropped (a node that stops reading --
#: SIGSTOP, a stall -- must not block the bus; at 100 Hz with 50 neighbours this is > 1 s of input)
RING = 8192
#: how often a loop waiting for quiet samples (:attr:`Inbound.want_quiet`) polls them, seconds
POLL_S = 0.0002
#: the longest slice a long wait backs off to (each slice is a wake-up)
POLL_MAX_S = 0.002

#: one inbound sample: (tag given at subscription, key, payload); liveliness payloads are b"+" / b"-"
Item = tuple[str, str, bytes]


class Inbound:
    """All subscriptions of a node merged into one thread-safe queue.

    Parameters
    ----------
    bus : Bus
        Where the subscriptions are declared.
    quiet : bool
        Honour ``wake=False`` subscriptions (``CORRAL_QUIET``; off: every sample wakes the loop).
    """

    def __init__(self, bus: Bus, quiet: bool = True, poll_s: float = POLL_S) -> None:
        self.bus = bus
        self.quiet_enabled = quiet
        self.poll_s = poll_s
        self.q: queue.SimpleQueue[Item | None] = queue.SimpleQueue()
        self._quiet: collections.deque[Item] = collections.deque()
        self._polled: list[tuple[str, Polled]] = []
        #: polls that found a quiet ring full (samples may have been dropped while the loop did not read)
        self.ring_full = 0
        #: set while the main loop waits for quiet samples: it then re-polls them every ``poll_s``
        self.want_quiet = False
        self._subs: list[Any] = []

    def subscribe(self, key: str, tag: str, wake: bool = True, polled: bool = True) -> None:
        """Queue every sample on ``key`` (may contain wildcards) under ``tag``.

        ``wake=False``: a quiet subscription, returned by the next :meth:`get` without waking
        the loop.  ``polled=True``: the samples wait in a ring on the bus side
        (:meth:`Bus.subscribe_polled`, ``RING`` deep), without a callback or a thread wake-up
        per sample (each costs two context switches and a GIL hand-over) -- for inputs read at
        known times: neighbour states in real time, the world's commands in real time, the
        measurement in a follower's slot.  ``polled=False``: a callback holds each sample and
        wakes the loop only while it waits for quiet samples (:attr:`want_quiet`) -- for inputs
        a loop usually has, but must not wait a polling slice for when it does not (neighbour
        states in lockstep: on the critical path of every tick).
        """
        if not wake and self.quiet_enabled:
            if polled:
                self._polled.append((tag, self.bus.subscribe_polled(key, RING)))
                return
            held, put_wake = self._quiet, self.q.put

            def on_held(k: str, data: bytes) -> None:
                held.append((tag, k, data))
                if self.want_quiet:
                    put_wake(None)  # wake the waiting loop

            self._subs.append(self.bus.subscribe(key, on_held))
            return
        put = self.q.put

        def on_sample(k: str, data: bytes) -> None:
            put((tag, k, data))

        self._subs.append(self.bus.subscribe(key, on_sample))

    def liveliness(self, key: str, tag: str) -> None:
        """Queue liveliness appearances and disappearances on ``key`` (payload ``b"+"`` or ``b"-"``)."""
        put = self.q.put

        def on_token(k: str, alive: bool) -> None:
            put((tag, k, b"+" if alive else b"-"))

        self._subs.append(self.bus.watch_tokens(key, on_token))

    def poll(self) -> None:
        """Move what the quiet subscriptions hold into the queue of quiet samples (in order per key)."""
        quiet = self._quiet
        for tag, sub in self._polled:
            n = 0
            while (got := sub.try_recv()) is not None:
                quiet.append((tag, got[0], got[1]))
                n += 1
            if n >= RING:  # the ring was full: its oldest samples may have been dropped (a stalled loop)
                self.ring_full += 1

    def get(self, timeout_s: float | None) -> Item | None:
        """Next sample (quiet ones first), or None after ``timeout_s``.

        While :attr:`want_quiet` is set, the wait is cut into slices (``poll_s``, doubling up to
        :data:`POLL_MAX_S`) and the quiet subscriptions are polled after each.
        """
        if not self._quiet and self._polled:
            self.poll()
        if self._quiet:
            return self._quiet.popleft()
        if timeout_s is not None and timeout_s <= 0:
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                return None
            return self._quiet.popleft() if item is None and self._quiet else item
        if self.want_quiet and self._polled:
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            slice_s = self.poll_s
            while True:
                left = slice_s if deadline is None else min(slice_s, deadline - time.monotonic())
                slice_s = min(2.0 * slice_s, POLL_MAX_S)  # a long wait (an overloaded machine) backs off
                if left <= 0:
                    return None
                try:
                    item = self.q.get(timeout=left)
                except queue.Empty:
                    self.poll()
                    if self._quiet:
                        return self._quiet.popleft()
                    continue
                if item is not None:
                    return item
                if self._quiet:  # a held sample's wake-up marker
                    return self._quiet.popleft()
        try:
            item = self.q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is None:  # a held sample's wake-up marker
            return self._quiet.popleft() if self._quiet else None
        return item

    def close(self) -> None:
        """Undeclare every subscription (the bus's own close would too; this keeps a node's close complete)."""
        subs, self._subs = self._subs, []
        polled, self._polled = self._polled, []
        for sub in [*subs, *(p for _, p in polled)]:
            sub.undeclare()
