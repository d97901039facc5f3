"""A node's inbound side: every subscription merged into one thread-safe queue.

Zenoh calls subscriber callbacks on its own threads; here each callback only
appends ``(tag, key, payload bytes)`` to a queue, and the node's main loop does
the decoding and all the work -- so no corral state is ever touched off the main
thread.  Two environment knobs tune the hand-off (read once, at import).
"""

from __future__ import annotations

import collections
import os
import queue
from typing import Any

import zenoh

__all__ = ["Inbound"]

#: zenoh's hand-off thread between its rx threads and the Python callbacks (CORRAL_INDIRECT=0: call the
#: callbacks on the rx threads; not measurably faster here, and a GIL holder waiting on zenoh could deadlock)
INDIRECT = os.environ.get("CORRAL_INDIRECT", "1") == "1"
#: quiet subscriptions (no wake-up per neighbour state; CORRAL_QUIET=0 to wake on every sample)
QUIET = os.environ.get("CORRAL_QUIET", "1") == "1"


class Inbound:
    """All subscriptions of a node merged into one thread-safe queue.

    Zenoh calls the subscriber callbacks on its own threads; each callback only
    appends ``(tag, key, payload bytes)`` to the queue, the node's main loop does
    the decoding and all the work.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.q: queue.SimpleQueue[tuple[str, str, bytes] | None] = queue.SimpleQueue()
        self._quiet: collections.deque[tuple[str, str, bytes]] = collections.deque()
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
        if not wake and QUIET:
            quiet = self._quiet

            def on_quiet(sample: zenoh.Sample) -> None:
                quiet.append((tag, str(sample.key_expr), sample.payload.to_bytes()))
                if self.want_quiet:
                    put(None)  # wake the waiting loop

            self._subs.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_quiet, indirect=INDIRECT)))
            return

        def on_sample(sample: zenoh.Sample) -> None:
            put((tag, str(sample.key_expr), sample.payload.to_bytes()))

        self._subs.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=INDIRECT)))

    def liveliness(self, key: str, tag: str) -> None:
        """Queue liveliness put/delete events on ``key`` (``payload`` is b"+" or b"-")."""
        put = self.q.put

        def on_token(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            put((tag, str(sample.key_expr), b"+" if alive else b"-"))

        self._subs.append(self.session.liveliness().declare_subscriber(key, on_token, history=True))

    def get(self, timeout_s: float | None) -> tuple[str, str, bytes] | None:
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
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # session may already be closed
                pass
        self._subs.clear()
