"""Mutual TLS in the bus config, the --pki/--cert-name options, and the launcher's secure checks."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from corral.launcher import LaunchConf, check_conf, launch
from runtime.bus import BusConf, add_bus_arguments, bus_conf_from_args, make_config, tls_conf
from runtime.router import AclAudit, router_conf
from wire.overrides import with_overrides
from wire.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]


def _get(cfg, key: str):  # noqa: ANN001, ANN202
    return json.loads(cfg.get_json(key))


def test_client_presents_its_certificate_and_speaks_only_tls() -> None:
    cfg = make_config(BusConf(mode="client", listen=(), connect=("tls/127.0.0.1:7447",), tls=tls_conf("/p", "agent-3")))
    tls = _get(cfg, "transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["root_ca_certificate"] == "/p/ca.crt"
    assert tls["connect_certificate"] == "/p/agent-3.crt" and tls["connect_private_key"] == "/p/agent-3.key"
    assert tls["listen_certificate"] is None  # a client listens on nothing
    assert _get(cfg, "transport/link/protocols") == ["tls"]


def test_router_listens_and_dials_with_the_same_certificate() -> None:
    cfg = make_config(router_conf(("tls/127.0.0.1:7447",), connect=("tls/10.0.0.1:7447",), pki="/p",
                                  cert_name="router-b", acl={"enabled": True, "default_permission": "deny"}))
    tls = _get(cfg, "transport/link/tls")
    assert tls["listen_certificate"] == tls["connect_certificate"] == "/p/router-b.crt"
    assert _get(cfg, "access_control/default_permission") == "deny"
    assert _get(cfg, "connect/endpoints") == ["tls/10.0.0.1:7447"]


def test_plain_config_has_no_tls_restriction() -> None:
    cfg = make_config(BusConf(mode="client", listen=(), connect=("tcp/127.0.0.1:7447",)))
    assert _get(cfg, "transport/link/protocols") is None


def test_pki_without_cert_name_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    assert bus_conf_from_args(p.parse_args(["--pki", "d", "--cert-name", "world"])).tls == tls_conf("d", "world")
    with pytest.raises(SystemExit) as exc:
        bus_conf_from_args(p.parse_args(["--pki", "d"]))
    assert exc.value.code == 2 and "--cert-name" in capsys.readouterr().err


def test_secure_needs_the_router_and_pki_needs_secure() -> None:
    assert check_conf(LaunchConf(secure=True, bus="router")) == ""
    assert "--bus router" in check_conf(LaunchConf(secure=True, bus="peer"))
    assert "--secure" in check_conf(LaunchConf(pki_dir="x"))


def test_a_given_pki_missing_a_certificate_fails_before_any_process(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from corral.pki import ensure_pki

    sc = with_overrides(load_scenario(ROOT / "tests" / "data" / "crossing.toml"), duration_s=0.1)
    ensure_pki(tmp_path / "pki", ["world", "leaders", "router", "launcher", "recorder", "agent-1"])  # no agent-2
    out = tmp_path / "run"
    assert launch(sc, LaunchConf(secure=True, pki_dir=str(tmp_path / "pki")), "x.toml", out, quiet=True) is None
    err = capsys.readouterr().err
    assert "agent-2.crt" in err and "agent-2.key" in err
    assert not (out / "logs" / "router.log").exists() and not (out / "bus.json").exists()


def test_acl_audit_counts_denied_lines_per_certificate() -> None:
    a = AclAudit()
    zid = "2e6359540c2afba8fd566fe7581a714"
    lines = [f"\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m: {zid} on Interface(lo)+"
             f"CertCommonName(agent-5)+Transport(Tls)+{zid} is unauthorized to Put (ingress) on corral/r/agent/3/cmd",
             *[f"access_control: Using cached result: {zid} is unauthorized to Put (ingress) on corral/r/agent/3/cmd"]
             * 3,
             f"access_control: Using cached result: {zid} is authorized to Put (ingress) on corral/r/agent/5/cmd",
             "access_control: Using cached result: ffff is unauthorized to Put (egress) on corral/r/world/tick",
             "2026 INFO router corral.router: a line of the router's own"]
    kept = [line for line in lines if not a.feed(line)]
    assert kept == [lines[-1]]
    c = a.counts()
    assert c["denied"] == 4 and c["denied_ingress"] == 3 and c["denied_egress"] == 1
    rows = {(r["subject"], r["flow"], r["key"]): r["messages"] for r in c["by_rule"]}
    assert rows[("agent-5", "ingress", "corral/r/agent/3/cmd")] == 3
    assert rows[("ffff", "egress", "corral/r/world/tick")] == 1  # a client never named: its zid
