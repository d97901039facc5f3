"""A follower accepts a state (or probe) only from the process that owns its key (docs/security.md)."""

from __future__ import annotations

from agent.process.loop import _sent_by_owner
from wire.messages import CtlMsg, Header, StateMsg

KEYS = {2: "corral/r/agent/2/state", 11: "corral/r/leader/11/state"}
LEADERS = frozenset({11, 12})


def _state(sender: str, aid: int) -> StateMsg:
    return StateMsg(Header(sender, 1, 0, 0.0), aid, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])


def test_follower_state_from_its_own_process_only() -> None:
    assert _sent_by_owner(_state("agent-2", 2), KEYS[2], KEYS, LEADERS)
    assert not _sent_by_owner(_state("agent-5", 2), KEYS[2], KEYS, LEADERS)
    assert not _sent_by_owner(_state("world", 2), KEYS[2], KEYS, LEADERS)


def test_leader_state_from_the_leaders_process_or_one_hosting_it() -> None:
    for sender in ("leaders", "leader-11", "leader-11-12", "leader-12-11"):
        assert _sent_by_owner(_state(sender, 11), KEYS[11], KEYS, LEADERS), sender
    for sender in ("leader-12", "leader-111", "agent-11", "leadersX"):
        assert not _sent_by_owner(_state(sender, 11), KEYS[11], KEYS, LEADERS), sender


def test_probe_must_name_the_key_it_came_on() -> None:
    probe = lambda sender, value: CtlMsg(Header(sender, 1, -1, 0.0), "probe", value=value)  # noqa: E731
    assert _sent_by_owner(probe("agent-2", 2), KEYS[2], KEYS, LEADERS)
    assert not _sent_by_owner(probe("agent-2", 11), KEYS[2], KEYS, LEADERS)  # a probe claiming another sender
    assert not _sent_by_owner(probe("agent-3", 2), KEYS[2], KEYS, LEADERS)


def test_a_state_on_a_foreign_key_is_left_to_the_kind_check() -> None:
    assert _sent_by_owner(_state("agent-2", 2), KEYS[11], KEYS, LEADERS)  # AgentLoop.handle counts it as "kind"
