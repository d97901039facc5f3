"""A node's inbound side: every subscription merged into one thread-safe queue.

The bus calls subscriber callbacks on its own threads; here each callback only
appends ``(tag, key, payload bytes)`` to a queue, and the node's main loop does
the decoding and all the work -- so no corral state is ever touched off the main
thread.
"""

from __future__ import annotations

import collections
import queue
from typing import Any

from .bus import Bus

__all__ = ["Inbound", "Item"]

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

    def __init__(self, bus: Bus, quiet: bool = True) -> None:
        self.bus = bus
        self.quiet_enabled = quiet
        self.q: queue.SimpleQueue[Item | None] = queue.SimpleQueue()
        self._quiet: collections.deque[Item] = collections.deque()
        #: set while the main loop waits for quiet samples: then they wake it too
        self.want_quiet = False
        self._subs: list[Any] = []

    def subscribe(self, key: str, tag: str, wake: bool = True) -> None:
        """Queue every sample on ``key`` (may contain wildcards) under ``tag``.

        ``wake=False``: the sample is kept without waking the main loop (unless it set
        :attr:`want_quiet`); it is returned by the next :meth:`get` -- for inputs that are
        normally there before they are needed (neighbour states in lockstep), this saves a
        thread wake-up per message.
        """
        put = self.q.put
        if not wake and self.quiet_enabled:
            quiet = self._quiet

            def on_quiet(k: str, data: bytes) -> None:
                quiet.append((tag, k, data))
                if self.want_quiet:
                    put(None)  # wake the waiting loop

            self._subs.append(self.bus.subscribe(key, on_quiet))
            return

        def on_sample(k: str, data: bytes) -> None:
            put((tag, k, data))

        self._subs.append(self.bus.subscribe(key, on_sample))

    def liveliness(self, key: str, tag: str) -> None:
        """Queue liveliness appearances and disappearances on ``key`` (payload ``b"+"`` or ``b"-"``)."""
        put = self.q.put

        def on_token(k: str, alive: bool) -> None:
            put((tag, k, b"+" if alive else b"-"))

        self._subs.append(self.bus.watch_tokens(key, on_token))

    def get(self, timeout_s: float | None) -> Item | None:
        """Next sample (quiet ones first), or None after ``timeout_s`` (or on a wake-up marker)."""
        if self._quiet:
            return self._quiet.popleft()
        try:
            item = self.q.get(timeout=timeout_s) if timeout_s is None or timeout_s > 0 else self.q.get_nowait()
        except queue.Empty:
            return None
        if item is None:
            return self._quiet.popleft() if self._quiet else None
        return item

    def close(self) -> None:
        """Undeclare every subscription (the bus's own close would too; this keeps a node's close complete)."""
        subs, self._subs = self._subs, []
        for sub in subs:
            sub.undeclare()
