"""runtime.acl: who may put and subscribe what, evaluated on the generated Zenoh config.

The evaluator below reads the config the way Zenoh's access control does (deny by
default; a message is allowed when a rule of a policy of the sender's subject lists
its message type, flow and a key expression that includes the key), independently
of how :func:`acl_config` builds it; the expectations come from the scenario's edges.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.acl import acl_config
from wire.keys import key_matches
from wire.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "scenarios" / "paper.toml"
RUN = "r1"
R = f"corral/{RUN}"


def allowed(cfg: dict, cn: str, message: str, flow: str, key: str) -> bool:
    subjects = {s["id"] for s in cfg["subjects"] if cn in s.get("cert_common_names", [])}
    rules = {r["id"]: r for r in cfg["rules"]}
    for pol in cfg["policies"]:
        if subjects & set(pol["subjects"]):
            for rid in pol["rules"]:
                r = rules[rid]
                if message in r["messages"] and flow in r["flows"] and r["permission"] == "allow" \
                        and any(key_matches(e, key) for e in r["key_exprs"]):
                    return True
    return cfg["default_permission"] == "allow"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def cfg(sc):
    return acl_config(sc, RUN)


def _procs(sc) -> list[str]:
    return [f"agent-{i}" for i in sc.follower_ids] + ["world", "leaders", "recorder", "launcher", "intruder"]


def test_deny_by_default_and_enabled(cfg) -> None:
    assert cfg["enabled"] is True and cfg["default_permission"] == "deny"


def test_each_follower_puts_only_its_own_keys(sc, cfg) -> None:
    for i in sc.follower_ids:
        for key in (f"{R}/agent/{i}/cmd", f"{R}/agent/{i}/state"):
            who = [p for p in _procs(sc) if allowed(cfg, p, "put", "ingress", key)]
            assert who == [f"agent-{i}"], (key, who)
    assert not allowed(cfg, "agent-5", "put", "ingress", f"{R}/agent/3/cmd")
    assert allowed(cfg, "agent-5", "put", "ingress", f"{R}/report/agent-5")
    assert not allowed(cfg, "agent-5", "put", "ingress", f"{R}/report/agent-3")
    assert not allowed(cfg, "agent-5", "put", "ingress", f"{R}/ctl/world")


def test_only_the_world_puts_ticks_and_only_the_leaders_leader_states(sc, cfg) -> None:
    assert [p for p in _procs(sc) if allowed(cfg, p, "put", "ingress", f"{R}/world/tick")] == ["world"]
    for lid in sc.leader_ids:
        assert [p for p in _procs(sc) if allowed(cfg, p, "put", "ingress", f"{R}/leader/{lid}/state")] == ["leaders"]
    assert not allowed(cfg, "leaders", "put", "ingress", f"{R}/agent/1/state")
    assert not allowed(cfg, "leaders", "put", "ingress", f"{R}/leader/99/state")  # not a leader of the scenario


def test_recorder_only_subscribes_and_launcher_only_ctl(sc, cfg) -> None:
    keys = [f"{R}/agent/3/cmd", f"{R}/world/tick", f"{R}/ctl/recorder", f"{R}/report/recorder", f"{R}/ctl/world"]
    assert not any(allowed(cfg, "recorder", "put", "ingress", k) for k in keys)
    assert allowed(cfg, "recorder", "declare_subscriber", "ingress", f"{R}/**")
    assert allowed(cfg, "recorder", "put", "egress", f"{R}/agent/3/cmd")
    assert allowed(cfg, "launcher", "put", "ingress", f"{R}/ctl/launcher")
    assert not allowed(cfg, "launcher", "put", "ingress", f"{R}/ctl/world")
    assert allowed(cfg, "launcher", "put", "egress", f"{R}/report/agent-3")
    assert allowed(cfg, "launcher", "put", "egress", f"{R}/ctl/world")


def test_a_follower_hears_exactly_its_in_neighbours(sc, cfg) -> None:
    leaders = set(sc.leader_ids)
    for i in sc.follower_ids:
        inn = {src for dc in sc.delay_class for src, dst in dc.edges if dst == i}
        for j in list(sc.follower_ids) + list(sc.leader_ids):
            key = f"{R}/leader/{j}/state" if j in leaders else f"{R}/agent/{j}/state"
            assert allowed(cfg, f"agent-{i}", "put", "egress", key) == (j in inn), (i, j)
            assert allowed(cfg, f"agent-{i}", "declare_subscriber", "ingress", key) == (j in inn), (i, j)
        for key in (f"{R}/world/tick", f"{R}/ctl/world", f"{R}/ctl/launcher"):
            assert allowed(cfg, f"agent-{i}", "put", "egress", key)
        assert not allowed(cfg, f"agent-{i}", "put", "egress", f"{R}/agent/{i}/cmd")  # nobody's commands
        assert allowed(cfg, f"agent-{i}", "liveliness_token", "ingress", f"{R}/alive/agent-{i}")
        assert not allowed(cfg, f"agent-{i}", "liveliness_token", "ingress", f"{R}/alive/world")


def test_an_unknown_certificate_gets_nothing(sc, cfg) -> None:
    for msg, flow, key in (("put", "ingress", f"{R}/agent/3/cmd"), ("declare_subscriber", "ingress", f"{R}/**"),
                           ("put", "egress", f"{R}/world/tick"), ("liveliness_token", "ingress", f"{R}/alive/world")):
        assert not allowed(cfg, "intruder", msg, flow, key)


def test_other_runs_keys_are_outside_every_rule(sc, cfg) -> None:
    for p in _procs(sc):
        assert not allowed(cfg, p, "put", "ingress", "corral/other/agent/3/cmd")
        assert not allowed(cfg, p, "put", "egress", "corral/other/world/tick")


def test_peer_routers_exchange_the_run(sc) -> None:
    cfg = acl_config(sc, RUN, routers=("router-b",))
    assert allowed(cfg, "router-b", "put", "ingress", f"{R}/agent/3/cmd")
    assert allowed(cfg, "router-b", "liveliness_token", "egress", f"{R}/alive/world")
    assert not allowed(cfg, "router-b", "put", "ingress", "corral/other/x")
    assert not allowed(cfg, "router-c", "put", "ingress", f"{R}/agent/3/cmd")
