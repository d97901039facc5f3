"""Default Zenoh endpoints of a node (``runtime.bus``): loopback stays on loopback."""

from __future__ import annotations

import argparse

import pytest

from runtime.bus import add_bus_arguments, bus_conf_from_args, default_listen


def _conf(*argv: str):
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return bus_conf_from_args(p.parse_args(list(argv)))


@pytest.mark.parametrize("connect, expected", [
    ((), ("tcp/127.0.0.1:0",)),
    (("tcp/127.0.0.1:7447",), ("tcp/127.0.0.1:0",)),
    (("tcp/localhost:7447", "tcp/[::1]:7448"), ("tcp/127.0.0.1:0",)),
    (("tcp/10.231.0.1:7447",), ("tcp/0.0.0.0:0",)),
    (("tcp/127.0.0.1:7447", "udp/192.168.5.2:7447"), ("tcp/0.0.0.0:0",)),
    (("tcp/[fd00::1]:7447",), ("tcp/0.0.0.0:0",)),
])
def test_default_listen_follows_the_connect_endpoints(connect, expected) -> None:
    assert default_listen(connect) == expected


def test_explicit_listen_and_client_mode_win() -> None:
    assert _conf("--connect", "tcp/10.0.0.1:7447", "--listen", "tcp/10.0.0.2:0").listen == ("tcp/10.0.0.2:0",)
    assert _conf("--mode", "client", "--connect", "tcp/10.0.0.1:7447").listen == ()
    assert _conf("--connect", "tcp/10.0.0.1:7447").listen == ("tcp/0.0.0.0:0",)
    assert _conf().listen == ("tcp/127.0.0.1:0",)
