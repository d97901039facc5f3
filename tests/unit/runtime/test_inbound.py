"""The inbound queue: waking and quiet (polled) subscriptions on the in-memory bus."""

from __future__ import annotations

import threading
import time

from runtime import inbound
from runtime.inbound import Inbound
from runtime.memory import MemoryHub


def test_quiet_samples_do_not_wake_but_come_first_in_order() -> None:
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"))
    inb.subscribe("r/state/*", "state", wake=False)
    inb.subscribe("r/ctl", "ctl")
    put_state, put_ctl = hub.bus("a").publisher("r/state/1"), hub.bus("b").publisher("r/ctl")
    put_state(b"s0")
    put_state(b"s1")
    assert inb.q.qsize() == 0  # nothing was handed to the waiting side
    put_ctl(b"c0")
    assert inb.q.qsize() == 1
    got = [inb.get(0) for _ in range(4)]
    assert got == [("state", "r/state/1", b"s0"), ("state", "r/state/1", b"s1"), ("ctl", "r/ctl", b"c0"), None]


def test_a_waiting_loop_polls_quiet_samples_within_the_timeout() -> None:
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"))
    inb.subscribe("r/state/1", "state", wake=False)
    put = hub.bus("a").publisher("r/state/1")
    threading.Timer(0.05, put, args=(b"late",)).start()
    t0 = time.monotonic()
    assert inb.get(0.5) is None  # not waiting for quiet samples: only the timeout ends the wait
    assert time.monotonic() - t0 >= 0.45
    assert inb.get(0) == ("state", "r/state/1", b"late")
    threading.Timer(0.05, put, args=(b"later",)).start()
    inb.want_quiet = True
    t0 = time.monotonic()
    assert inb.get(2.0) == ("state", "r/state/1", b"later")
    waited = time.monotonic() - t0
    assert 0.04 <= waited < 0.05 + 2 * inbound.POLL_MAX_S + 0.1  # found within a slice of its arrival
    t0 = time.monotonic()
    assert inb.get(0.03) is None  # and the timeout still bounds the wait
    assert 0.025 <= time.monotonic() - t0 < 0.2


def test_a_full_ring_drops_the_oldest_and_close_undeclares(monkeypatch) -> None:
    monkeypatch.setattr(inbound, "RING", 3)
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"))
    inb.subscribe("r/x", "x", wake=False)
    put = hub.bus("a").publisher("r/x")
    for i in range(5):
        put(bytes([i]))
    assert [inb.get(0)[2] for _ in range(3)] == [b"\x02", b"\x03", b"\x04"]
    inb.close()
    put(b"after")
    assert inb.get(0) is None


def test_quiet_off_makes_every_subscription_wake() -> None:
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"), quiet=False)
    inb.subscribe("r/x", "x", wake=False)
    hub.bus("a").publisher("r/x")(b"1")
    assert inb.q.qsize() == 1 and inb.get(0) == ("x", "r/x", b"1")


def test_a_full_ring_is_counted(monkeypatch) -> None:
    monkeypatch.setattr(inbound, "RING", 3)
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"))
    inb.subscribe("r/x", "x", wake=False)
    put = hub.bus("a").publisher("r/x")
    put(b"1")
    put(b"2")
    inb.poll()
    assert inb.ring_full == 0
    for i in range(4):
        put(bytes([i]))
    inb.poll()
    assert inb.ring_full == 1


def test_held_samples_wake_only_a_waiting_loop() -> None:
    """``polled=False``: a callback holds each sample; the loop is woken only while it waits for them."""
    hub = MemoryHub()
    inb = Inbound(hub.bus("me"))
    inb.subscribe("r/s", "state", wake=False, polled=False)
    put = hub.bus("a").publisher("r/s")
    put(b"1")
    assert inb.q.qsize() == 0 and inb.get(0) == ("state", "r/s", b"1")
    inb.want_quiet = True
    threading.Timer(0.05, put, args=(b"2",)).start()
    t0 = time.monotonic()
    assert inb.get(5.0) == ("state", "r/s", b"2")
    assert time.monotonic() - t0 < 1.0  # woken by the sample, not by a timeout
    inb.want_quiet = False
