"""Polled subscriptions over real Zenoh sessions on 127.0.0.1: order, keys, and a ring that drops the oldest."""

from __future__ import annotations

import time

from runtime.bus import BusConf, free_port, open_bus


def _drain_until(sub, n: int, timeout_s: float = 5.0) -> list[tuple[str, bytes]]:
    got: list[tuple[str, bytes]] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        item = sub.try_recv()
        if item is None:
            time.sleep(0.005)
        else:
            got.append(item)
    return got


def test_polled_subscription_between_two_sessions() -> None:
    port = free_port()
    with open_bus(BusConf(None, "peer", (f"tcp/127.0.0.1:{port}",), ())) as a, \
            open_bus(BusConf(None, "peer", (), (f"tcp/127.0.0.1:{port}",))) as b:
        sub = b.subscribe_polled("t/x/*", 4)
        assert sub.try_recv() is None
        put = a.publisher("t/x/1")
        deadline = time.monotonic() + 5.0  # the subscription must have reached the other session
        while time.monotonic() < deadline:
            put(b"probe")
            if _drain_until(sub, 1, 0.05):
                break
        assert time.monotonic() < deadline, "no sample through the polled subscription within 5 s"
        time.sleep(0.2)
        while sub.try_recv() is not None:
            pass
        for i in range(3):
            put(bytes([i]))
        assert _drain_until(sub, 3) == [("t/x/1", b"\x00"), ("t/x/1", b"\x01"), ("t/x/1", b"\x02")]
        for i in range(10):  # nobody reads: the ring keeps the newest 4
            put(bytes([10 + i]))
        time.sleep(0.5)
        assert [d for _, d in _drain_until(sub, 4)] == [bytes([16]), bytes([17]), bytes([18]), bytes([19])]
        assert sub.try_recv() is None


def test_realtime_streams_drop_when_congested_and_everything_else_blocks() -> None:
    """``publisher(key, drop=True)``: Zenoh's DROP congestion control (a paused subscriber must not hold
    a realtime publisher back); the default stays BLOCK (control messages, reports, lockstep)."""
    import zenoh

    port = free_port()
    with open_bus(BusConf(None, "peer", (f"tcp/127.0.0.1:{port}",), ())) as a:
        assert a.publisher("t/x/1", drop=True).__self__.congestion_control == zenoh.CongestionControl.DROP
        assert a.publisher("t/x/2").__self__.congestion_control == zenoh.CongestionControl.BLOCK
