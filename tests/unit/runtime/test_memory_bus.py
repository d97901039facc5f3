"""runtime.memory: the in-memory bus behaves like Zenoh where the loops rely on it."""

from __future__ import annotations

from runtime.memory import MemoryHub
from runtime.node import Node
from wire.keys import key_matches


def test_key_expressions_like_zenoh() -> None:
    assert key_matches("corral/r/agent/*/cmd", "corral/r/agent/3/cmd")
    assert not key_matches("corral/r/agent/*/cmd", "corral/r/agent/3/state")
    assert not key_matches("corral/r/agent/*/cmd", "corral/r/agent/cmd")  # * is exactly one chunk
    assert key_matches("corral/**", "corral/r/agent/3/cmd")
    assert key_matches("corral/r/**", "corral/r")  # ** may be no chunk
    assert not key_matches("corral/r", "corral/r/x")


def test_puts_reach_matching_subscribers_in_order() -> None:
    hub = MemoryHub()
    a, b = hub.bus("a"), hub.bus("b")
    got: list[tuple[str, bytes]] = []
    b.subscribe("k/*", lambda key, data: got.append((key, data)))
    put = a.publisher("k/1")
    for i in range(3):
        put(bytes([i]))
    a.publisher("other")(b"x")
    assert got == [("k/1", b"\x00"), ("k/1", b"\x01"), ("k/1", b"\x02")]


def test_tokens_have_history_and_vanish_with_their_participant() -> None:
    hub = MemoryHub()
    a, b = hub.bus("a"), hub.bus("b")
    a.declare_token("alive/a")
    seen: list[tuple[str, bool]] = []
    b.watch_tokens("alive/*", lambda key, alive: seen.append((key, alive)))
    assert seen == [("alive/a", True)]  # present before the watcher: announced (history)
    a.close()
    assert seen == [("alive/a", True), ("alive/a", False)]
    a.publisher("k")(b"dropped")  # a closed participant puts nothing
    assert all(key != "k" for key, _ in hub.log)


def test_node_is_a_context_manager_that_undeclares() -> None:
    hub = MemoryHub()
    watcher = hub.bus("w")
    seen: list[bool] = []
    watcher.watch_tokens("corral/r/alive/*", lambda key, alive: seen.append(alive))
    bus = hub.bus("n")
    with Node("agent-1", "r", bus) as node:
        node.inbound.subscribe("corral/r/ctl/*", "ctl")
        node.declare_alive()
        hub.bus("x").publisher("corral/r/ctl/world")(b"hello")
        assert node.inbound.get(1.0) == ("ctl", "corral/r/ctl/world", b"hello")
    assert seen == [True, False]
    hub.bus("x").publisher("corral/r/ctl/world")(b"again")
    assert node.inbound.get(0) is None  # subscription gone with the node
