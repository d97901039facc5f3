"""corral.launcher: which processes a run has and what each is told (no process is started)."""

from __future__ import annotations

from pathlib import Path

from corral.launcher import LaunchConf, _children, conf_from_args
from corral.run_cli import build_parser
from runtime.bus import BusConf
from runtime.conf import NodeConf
from runtime.settings import Settings
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def kids(conf: LaunchConf, tmp: Path) -> dict[str, list[str]]:
    sc = load_scenario(PAPER)
    nconf = NodeConf(scenario=str(PAPER), run_id="t", bus=BusConf())
    return {c.name: c.argv for c in _children(sc, nconf, 7447, tmp, conf, ["--viewer", "none"])}


def test_router_bus_every_node_is_a_client_of_the_router(tmp_path) -> None:
    argv = kids(LaunchConf(), tmp_path)
    assert set(argv) == {"router", "world", "recorder", "leaders"} | {f"agent-{i}" for i in range(1, 11)}
    assert "--listen" in argv["router"] and "tcp/127.0.0.1:7447" in argv["router"]
    for name in ("world", "leaders", "agent-3"):
        a = argv[name]
        assert a[a.index("--mode") + 1] == "client" and a[a.index("--connect") + 1] == "tcp/127.0.0.1:7447"
        assert "--listen" not in a


def test_peer_bus_the_world_listens(tmp_path) -> None:
    argv = kids(LaunchConf(bus="peer"), tmp_path)
    assert "router" not in argv
    assert argv["world"][argv["world"].index("--listen") + 1] == "tcp/127.0.0.1:7447"


def test_record_decimate_reaches_the_recorder(tmp_path) -> None:
    args = build_parser().parse_args([str(PAPER), "--record-decimate", "none"])
    conf = conf_from_args(args, Settings())
    rec = kids(conf, tmp_path)["recorder"]
    assert rec[rec.index("--decimate") + 1] == "none"
    default = kids(LaunchConf(), tmp_path)["recorder"]
    assert "--decimate" not in default  # the recorder's own default


def _children_of(conf: LaunchConf, tmp: Path, sc=None):  # noqa: ANN001, ANN202
    sc = sc or load_scenario(PAPER)
    nconf = NodeConf(scenario=str(PAPER), run_id="t", bus=BusConf(), options=conf.options)
    return {c.name: c for c in _children(sc, nconf, 7447, tmp, conf, ["--viewer", "none"])}


def test_agents_per_process_groups_the_followers(tmp_path) -> None:
    kids_ = _children_of(LaunchConf(agents_per_process=4), tmp_path)
    groups = {n: c for n, c in kids_.items() if n.startswith("agent")}
    assert sorted(groups) == ["agents-1-4", "agents-5-8", "agents-9-10"]
    assert groups["agents-5-8"].members == ("agent-5", "agent-6", "agent-7", "agent-8")
    a = groups["agents-9-10"].argv
    assert [a[i + 1] for i, x in enumerate(a) if x == "--id"] == ["9", "10"]
    single = _children_of(LaunchConf(), tmp_path)["agent-3"]
    a = single.argv
    assert [a[i + 1] for i, x in enumerate(a) if x == "--id"] == ["3"]


def test_nodes_get_one_zenoh_worker_per_runtime_unless_the_user_set_it(tmp_path, monkeypatch) -> None:
    from corral.launcher import NODE_ZENOH_RUNTIME

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    kids_ = _children_of(LaunchConf(), tmp_path)
    for name in ("world", "leaders", "agent-1"):
        assert kids_[name].env == {"ZENOH_RUNTIME": NODE_ZENOH_RUNTIME}
    assert kids_["router"].env is None  # the router serves every link: Zenoh's default
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 3))")
    assert _children_of(LaunchConf(), tmp_path)["agent-1"].env is None  # the user's own setting is inherited


def test_rt_priority_reaches_nodes_and_router(tmp_path) -> None:
    from runtime.conf import RunOptions

    kids_ = _children_of(LaunchConf(options=RunOptions(clock="realtime", rt_priority=20)), tmp_path)
    for name in ("world", "agent-2"):
        a = kids_[name].argv
        assert a[a.index("--rt-priority") + 1] == "20"
    r = kids_["router"].argv
    assert r[r.index("--rt-priority") + 1] == "21"  # the hub above the followers
    rec = kids_["recorder"].argv
    assert rec[rec.index("--rt-priority") + 1] == "1"  # below every loop, above the normal policy
    plain = _children_of(LaunchConf(), tmp_path)
    assert "--rt-priority" not in plain["router"].argv and "--rt-priority" not in plain["recorder"].argv
