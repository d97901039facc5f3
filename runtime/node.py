"""What every corral process has: a bus, the run's keys, a codec, an inbound queue.

:class:`Node` is a process's presence on the bus: its publishers (reliable,
blocking: nothing is dropped), its control messages, its end-of-run report, the
start handshake every node but the world goes through, and its liveliness token
(the world's way to notice a lost process).  :class:`Stop` is how any node leaves
its loop with an exit status.
"""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from typing import Callable

from wire.codec import MAX_PAYLOAD_BYTES, Codec, encode
from wire.keys import Keys
from wire.messages import CtlMsg, Header, Message

from .bus import Bus, Declared
from .inbound import Inbound

__all__ = ["Node", "Stop", "install_signal_handlers"]


class Stop(Exception):
    """Leave the node's loop: ``code`` is the exit status, ``reason`` one line."""

    def __init__(self, reason: str, code: int = 0) -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code


def install_signal_handlers() -> None:
    """SIGTERM/SIGINT raise :class:`Stop` in the main thread (clean shutdown, exit 0)."""

    def handler(signum: int, _frame: object) -> None:
        raise Stop(f"stopped by {signal.Signals(signum).name}", 0)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


class Node:
    """What every corral process has: a bus, the run's keys, a codec, an inbound queue.

    A context manager: leaving the ``with`` block undeclares its subscriptions and its
    liveliness token.  The bus itself is the caller's (opened and closed around the node).

    Parameters
    ----------
    proc : str
        Process name (``world``, ``leaders``, ``agent-3``, ``launcher``).
    run_id : str
        The run's key prefix chunk.
    bus : Bus
        An open bus (:class:`~runtime.bus.ZenohBus`, or a :class:`~runtime.memory.MemoryBus`).
    max_bytes : int
        Inbound payload size limit of the codec.
    report_dir : str, optional
        Also write the end-of-run report to ``report_dir/<proc>.msgpack``.
    quiet : bool
        Honour quiet subscriptions (see :class:`~runtime.inbound.Inbound`).
    """

    def __init__(self, proc: str, run_id: str, bus: Bus, max_bytes: int = MAX_PAYLOAD_BYTES,
                 report_dir: str | None = None, quiet: bool = True) -> None:
        self.proc = proc
        self.report_dir = report_dir
        self.keys = Keys(run_id)
        self.bus = bus
        self.codec = Codec(max_bytes)
        self.inbound = Inbound(bus, quiet)
        # the process's start time in ns: a restarted process (same name) has a larger incarnation, so
        # receivers can tell the new one (accept, start over) from a stale one (reject)
        self.incarnation = time.time_ns()
        self.clock_offset_s = 0.0  # added to every t_send (corral soak's clock_offset nemesis)
        self.published: Counter[str] = Counter()
        self._pubs: dict[str, Callable[[bytes], None]] = {}
        self._token: Declared | None = None
        self.declare(self.keys.report(proc))

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def hdr(self, seq: int) -> Header:
        return Header(self.proc, self.incarnation, seq, time.time() + self.clock_offset_s)

    def declare(self, key: str, drop: bool = False) -> Callable[[bytes], None]:
        """The publisher of ``key``: reliable, blocking congestion control (nothing is dropped) unless
        ``drop`` -- the periodic streams of a realtime run (tick, states, commands), where a put that would
        wait for a congested subscriber (a paused process) is dropped instead: the next period's message
        supersedes it, and a blocked world would hold every plant's clock back.

        Nodes declare their publishers before the handshake, so routing is settled by tick 0.
        """
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.bus.publisher(key, drop=drop) if drop else self.bus.publisher(key)
        return pub

    def put(self, key: str, msg: Message) -> None:
        """Publish ``msg`` on ``key``."""
        pub = self._pubs.get(key) or self.declare(key)
        pub(encode(msg))
        self.published[type(msg).__name__] += 1

    def report(self, msg: Message) -> None:
        """Publish the end-of-run report, and write it to ``report_dir/<proc>.msgpack`` when set
        (the launcher reads the file if the bus copy did not arrive before the process exited)."""
        data = encode(msg)
        if self.report_dir:
            path = os.path.join(self.report_dir, f"{self.proc}.msgpack")
            os.makedirs(self.report_dir, exist_ok=True)  # by-hand runs name a directory nobody created
            with open(path + ".tmp", "wb") as f:
                f.write(data)
            os.replace(path + ".tmp", path)
        self.declare(self.keys.report(self.proc))(data)

    def ctl(self, what: str, reason: str = "", t0_wall: float = 0.0, value: int = 0, seq: int = 0) -> None:
        self.put(self.keys.ctl(self.proc), CtlMsg(self.hdr(seq), what, reason, t0_wall, value))  # type: ignore[arg-type]

    def wait_start(self, handle: Callable[[str, str, bytes], None], ready: Callable[[], bool],
                   probe: Callable[[], None] | None, timeout_s: float,
                   reply: Callable[[], None] | None = None) -> CtlMsg:
        """Answer the world's pings until it sends ``start``; other traffic goes to ``handle``.

        ``ready()`` says whether this node has heard everything it needs (e.g. a probe
        from each in-neighbour); ``probe()`` is called every 20 ms so that others can
        check their paths to this node.  Raises :class:`Stop` on abort/stop or timeout.
        """
        deadline = time.monotonic() + timeout_s
        next_probe = 0.0
        while True:
            now = time.monotonic()
            if now > deadline:
                raise Stop(f"{self.proc}: no start from the world within {timeout_s:g} s", 1)
            if probe is not None and now >= next_probe:
                probe()
                next_probe = now + 0.02
            item = self.inbound.get(0.02)
            if item is None:
                continue
            tag, key, data = item
            if tag != "ctl":
                handle(tag, key, data)
                continue
            msg = self.codec.decode(data, CtlMsg, key)
            if msg is None:
                continue
            if msg.what == "ping" and ready():
                (reply or (lambda: self.ctl("ready")))()
            elif msg.what == "start":
                return msg
            elif msg.what in ("stop", "abort"):
                raise Stop(f"{msg.what} from {msg.hdr.sender} before start: {msg.reason}", 0)

    def declare_alive(self) -> None:
        """Declare the liveliness token ``corral/<run>/alive/<proc>`` (after the subscriptions)."""
        self._token = self.bus.declare_token(self.keys.alive(self.proc))

    def close(self) -> None:
        """Undeclare the subscriptions and the token (publishers go with the bus)."""
        self.inbound.close()
        token, self._token = self._token, None
        if token is not None:
            token.undeclare()
        self._pubs.clear()
