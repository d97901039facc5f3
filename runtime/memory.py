"""An in-process bus with the :class:`~runtime.bus.Bus` interface: loops tested without Zenoh.

A :class:`MemoryHub` is the shared medium; each participant gets its own
:class:`MemoryBus` from :meth:`MemoryHub.bus`.  Puts are delivered synchronously, in
order, to every matching subscriber (Zenoh's ``*``/``**`` key expressions); liveliness
tokens are announced to watchers (present ones first, like ``history=True``), and a
participant's tokens vanish when its bus closes, as when a process dies.  Thread-safe,
so several loops can run in threads of one test.
"""

from __future__ import annotations

import collections
import itertools
import threading
from dataclasses import dataclass
from typing import Callable

from wire.keys import key_matches

__all__ = ["MemoryHub", "MemoryBus"]


@dataclass
class _Decl:
    """One subscriber, token or token watcher on the hub."""

    hub: MemoryHub
    key: str
    owner: int
    callback: Callable | None = None

    def undeclare(self) -> None:
        self.hub._undeclare(self)


class _MemoryPolled:
    """A polled subscription on the hub: a ring filled by the putting thread."""

    def __init__(self, capacity: int) -> None:
        self.ring: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=capacity)
        self.decl: _Decl | None = None

    def push(self, key: str, data: bytes) -> None:
        self.ring.append((key, data))

    def try_recv(self) -> tuple[str, bytes] | None:
        try:
            return self.ring.popleft()
        except IndexError:
            return None

    def undeclare(self) -> None:
        if self.decl is not None:
            self.decl.undeclare()


class MemoryHub:
    """The medium that every :class:`MemoryBus` of one test shares."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[_Decl] = []
        self._watchers: list[_Decl] = []
        self._tokens: list[_Decl] = []
        self._ids = itertools.count(1)
        #: every put, in order: (key, payload) -- what a recorder on the bus would have seen
        self.log: list[tuple[str, bytes]] = []

    def bus(self, name: str = "") -> MemoryBus:
        """A new participant on the hub."""
        return MemoryBus(self, next(self._ids), name)

    # -- the participants' operations -----------------------------------------------
    def _put(self, key: str, data: bytes) -> None:
        with self._lock:
            self.log.append((key, data))
            subs = [s for s in self._subs if key_matches(s.key, key)]
        for s in subs:
            assert s.callback is not None
            s.callback(key, data)

    def _subscribe(self, owner: int, key: str, callback: Callable[[str, bytes], None]) -> _Decl:
        d = _Decl(self, key, owner, callback)
        with self._lock:
            self._subs.append(d)
        return d

    def _token(self, owner: int, key: str) -> _Decl:
        d = _Decl(self, key, owner)
        with self._lock:
            self._tokens.append(d)
            watchers = [w for w in self._watchers if key_matches(w.key, key)]
        for w in watchers:
            assert w.callback is not None
            w.callback(key, True)
        return d

    def _watch(self, owner: int, key: str, callback: Callable[[str, bool], None]) -> _Decl:
        d = _Decl(self, key, owner, callback)
        with self._lock:
            self._watchers.append(d)
            present = [t.key for t in self._tokens if key_matches(key, t.key)]
        for k in present:
            callback(k, True)
        return d

    def _undeclare(self, d: _Decl) -> None:
        with self._lock:
            for group in (self._subs, self._watchers):
                if d in group:
                    group.remove(d)
                    return
            if d not in self._tokens:
                return
            self._tokens.remove(d)
            watchers = [w for w in self._watchers if key_matches(w.key, d.key)]
        for w in watchers:
            assert w.callback is not None
            w.callback(d.key, False)

    def _close(self, owner: int) -> None:
        with self._lock:
            mine = [d for d in (*self._subs, *self._watchers, *self._tokens) if d.owner == owner]
        for d in mine:
            self._undeclare(d)


class MemoryBus:
    """One participant of a :class:`MemoryHub` (the :class:`~runtime.bus.Bus` interface)."""

    def __init__(self, hub: MemoryHub, owner: int, name: str) -> None:
        self.dropping: set[str] = set()  # keys whose publisher would drop when congested (Zenoh)
        self.hub, self._owner, self.name = hub, owner, name
        self.closed = False

    @property
    def ident(self) -> str:
        return f"mem-{self._owner}-{self.name}"

    def publisher(self, key: str, drop: bool = False) -> Callable[[bytes], None]:
        # in memory nothing is ever congested: ``drop`` changes nothing (kept to be inspected by tests)
        if drop:
            self.dropping.add(key)

        def put(data: bytes) -> None:
            if not self.closed:
                self.hub._put(key, data)

        return put

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> _Decl:
        return self.hub._subscribe(self._owner, key, callback)

    def subscribe_polled(self, key: str, capacity: int) -> _MemoryPolled:
        polled = _MemoryPolled(capacity)
        polled.decl = self.hub._subscribe(self._owner, key, polled.push)
        return polled

    def declare_token(self, key: str) -> _Decl:
        return self.hub._token(self._owner, key)

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> _Decl:
        return self.hub._watch(self._owner, key, callback)

    def close(self) -> None:
        """Leave the hub: every token of this participant vanishes (watchers see it go)."""
        if not self.closed:
            self.closed = True
            self.hub._close(self._owner)

    def __enter__(self) -> MemoryBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
