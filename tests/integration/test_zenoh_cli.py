"""``corral run --transport zenoh`` as a command: Ctrl-C stops everything, nodes by hand."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from runtime.bus import free_port


def sigint_as_in_a_terminal() -> None:
    """``preexec_fn``: SIGINT at its default disposition, as a terminal's Ctrl-C finds it.  A test run
    started in the background of a non-interactive shell (``cmd &``, ``nohup``) inherits SIGINT
    ignored, Python then installs no KeyboardInterrupt handler, and the run would go on to exit 0."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper.toml"
CLI = [sys.executable, "-m", "corral.cli"]


def _wait_for(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)  # polling interval of a bounded condition wait, not a synchronisation sleep


def _run_procs(marker: str) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if marker in " ".join(p.info["cmdline"] or []) and p.pid != psutil.Process().pid:
                out.append(p)
        except psutil.Error:
            pass
    return out


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_ctrl_c_stops_every_child_and_exits_nonzero(tmp_path: Path) -> None:
    out = tmp_path / "run"
    launcher = subprocess.Popen(CLI + ["run", str(PAPER), "--transport", "zenoh", "--duration", "120", "--out", str(out),
                                       "--quiet", "--uncertified"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True, preexec_fn=sigint_as_in_a_terminal)
    world_log = out / "logs" / "world.log"
    _wait_for(lambda: world_log.exists() and "start:" in world_log.read_text(), 60, "the world's start")
    children = [p for p in psutil.Process(launcher.pid).children(recursive=True)]
    # router, world, leaders, 10 agents, bus recorder, and the world's sink process (a child of the world)
    assert len(children) == 15, [" ".join(p.cmdline())[-80:] for p in children]
    assert sum("corral.viz.process_sink" in " ".join(p.cmdline()) for p in children) == 1
    launcher.send_signal(signal.SIGINT)  # what Ctrl-C in the terminal does to the launcher
    _, err = launcher.communicate(timeout=100)  # ~15 s normally; a loaded machine once took over 60 s
    assert launcher.returncode == 1
    assert b"interrupted (Ctrl-C)" in err
    gone, alive = psutil.wait_procs(children, timeout=5)
    assert not alive, [p.pid for p in alive]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "Ctrl-C" in summary["failure"]
    # the children stopped on the launcher's abort by themselves (no signal needed)
    assert all(p["rc"] == 0 for p in summary["processes"].values()), {n: (p["rc"], p["reason"]) for n, p in summary["processes"].items()}
    assert summary["recorder"]["rc"] == 0, summary["recorder"]
    assert summary["bus"]["mode"] == "router" and summary["bus"]["router"]["rc"] == 0, summary["bus"]
    assert not _run_procs(summary["run_id"])


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_nodes_by_hand_with_endpoints(tmp_path: Path) -> None:
    """The world, the leaders and one process per follower started by hand (as on several hosts)."""
    port = free_port()
    common = [str(PAPER), "--run-id", "byhand", "--duration", "0.5", "--zenoh-config",
              str(ROOT / "deploy" / "peer-loopback.json5")]
    procs = [subprocess.Popen(CLI + ["world"] + common + ["--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)]
    peer = ["--connect", f"tcp/127.0.0.1:{port}"]
    procs.append(subprocess.Popen(CLI + ["world", "--leaders", "all"] + common + peer, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE))
    for i in range(1, 11):
        procs.append(subprocess.Popen(CLI + ["agent", "--id", str(i)] + common + peer, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE))
    try:
        rcs = [p.wait(timeout=90) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert rcs == [0] * 12, [p.stderr.read().decode()[-500:] for p in procs if p.returncode]
    assert (tmp_path / "timeseries.npz").exists()


def test_bad_arguments_exit_2(tmp_path: Path) -> None:
    r = subprocess.run(CLI + ["agent", str(PAPER), "--run-id", "x", "--id", "99"], capture_output=True, timeout=60)
    assert r.returncode == 2 and b"not a follower" in r.stderr
    r = subprocess.run(CLI + ["world", str(tmp_path / "missing.toml"), "--run-id", "x"], capture_output=True,
                       timeout=60)
    assert r.returncode == 2 and b"cannot read" in r.stderr


def test_zenoh_arguments_fit_the_run_parser() -> None:
    from corral.launcher import conf_from_args
    from corral.run_cli import build_parser
    from runtime.settings import Settings

    p = build_parser()
    args = p.parse_args([str(PAPER), "--transport", "zenoh", "--clock", "realtime", "--speed", "10", "--loss", "0.1"])
    conf = conf_from_args(args, Settings())
    assert (conf.options.clock, conf.options.speed, conf.options.loss) == ("realtime", 10.0, 0.1)
    assert conf_from_args(p.parse_args([str(PAPER)]), Settings()).options.clock == "lockstep"
    # command line > environment > default
    env = Settings.from_env({"CORRAL_CLOCK": "realtime", "CORRAL_SPEED": "4"})
    assert conf_from_args(p.parse_args([str(PAPER)]), env).options.clock == "realtime"
    assert conf_from_args(p.parse_args([str(PAPER), "--clock", "lockstep"]), env).options.clock == "lockstep"
    assert conf_from_args(p.parse_args([str(PAPER)]), env).options.speed == 4.0
