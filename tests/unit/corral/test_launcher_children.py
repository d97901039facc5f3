"""corral.launcher: which processes a run has and what each is told (no process is started)."""

from __future__ import annotations

from pathlib import Path

from corral.launcher import LaunchConf, _children, conf_from_args
from corral.run_cli import build_parser
from corral.runtime.bus import BusConf
from corral.runtime.conf import NodeConf
from corral.runtime.settings import Settings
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
