"""Two emulated hosts (network namespaces, ``deploy/netns_demo.py``): lockstep over a real link.

Needs root; deselected by default (marker ``netns``).  Run with
``sudo .venv/bin/pytest -m netns tests/test_netns.py``.  Without root the tests fail
(on purpose, not skip): they exist to be run where they can run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import psutil
import pytest


def sigint_as_in_a_terminal() -> None:
    """``preexec_fn``: SIGINT at its default disposition, as a terminal's Ctrl-C finds it.  A test run
    started in the background of a non-interactive shell (``cmd &``, ``nohup``) inherits SIGINT
    ignored, Python then installs no KeyboardInterrupt handler, and the run would go on to exit 0."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "deploy" / "netns_demo.py"

pytestmark = pytest.mark.netns


def _need_root() -> None:
    assert os.geteuid() == 0, ("the netns tests create network namespaces and veth pairs and need root: run "
                               "`sudo .venv/bin/pytest -m netns tests/test_netns.py` (deselected by default)")


def _namespaces(tag: str) -> list[str]:
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10, check=True)
    return [line.split()[0] for line in r.stdout.splitlines() if tag in line]


def _procs(run_id: str, exclude: tuple[int, ...] = ()) -> list[int]:
    """Processes of the run: every node has ``--run-id RUN_ID`` on its command line (so has the demo)."""
    skip = {os.getpid(), *exclude}
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            cmd = p.info["cmdline"] or []
            if p.pid not in skip and any(a == "--run-id" and b == run_id for a, b in zip(cmd, cmd[1:])):
                out.append(p.pid)
        except psutil.Error:
            pass
    return out


@pytest.fixture
def run_id(request: pytest.FixtureRequest) -> Iterator[str]:
    """A fresh run id; after the test (and its assertions), whatever a failure left behind is removed
    so that one failing test does not leak namespaces into the machine."""
    rid = f"pt{os.getpid()}{request.node.name[5:8]}"
    yield rid
    for pid in _procs(rid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for ns in _namespaces(f"corral-{rid}-"):
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _assert_nothing_left(run_id: str) -> None:
    assert not _namespaces(f"corral-{run_id}-"), _namespaces(f"corral-{run_id}-")
    gone, alive = psutil.wait_procs([psutil.Process(p) for p in _procs(run_id) if psutil.pid_exists(p)], timeout=5)
    assert not alive, f"processes of run {run_id} left behind: {[p.pid for p in alive]}"


@pytest.mark.timeout(240)
@pytest.mark.parametrize("implicit_listen", [False, True], ids=["explicit-listen", "default-listen"])
def test_lockstep_over_two_namespaces_matches_inproc(tmp_path: Path, run_id: str, implicit_listen: bool) -> None:
    """World and leaders on host A, ten agents on host B, a 4 Mbit/s link between them.

    ``default-listen``: only the world is given ``--listen``; the others must pick an
    endpoint the other host can reach by themselves (``runtime.bus.default_listen``).
    """
    _need_root()
    r = subprocess.run([sys.executable, str(DEMO), "--duration", "4", "--rate-mbit", "4", "--run-id", run_id,
                        "--out", str(tmp_path), "--timeout", "150", "--wait-timeout", "20",
                        *(["--implicit-listen"] if implicit_listen else [])],
                       capture_output=True, text=True, timeout=200, cwd=ROOT)
    result = json.loads((tmp_path / "netns_summary.json").read_text()) if r.returncode in (0, 1) else {}
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout}\n{r.stderr[-2000:]}"
    assert result["status"] == "ok"
    assert result["digest_netns"] == result["digest_inproc"], result
    assert result["steps"] == 200
    assert result["messages"]["sent"] > 0 and result["messages"]["rejected"] == 0
    assert not result["cleanup_problems"], result["cleanup_problems"]
    assert len(result["hosts"]["b"]["nodes"]) == 10
    _assert_nothing_left(run_id)


@pytest.mark.timeout(240)
def test_secure_routers_over_two_namespaces_match_inproc(tmp_path: Path, run_id: str) -> None:
    """A router per host (router-b linked to router-a over the veth), every node a mutual-TLS client of its
    own host's router, each router enforcing the run's ACL; host B's certificate set holds no key of A's."""
    _need_root()
    r = subprocess.run([sys.executable, str(DEMO), "--duration", "4", "--secure", "--run-id", run_id,
                        "--out", str(tmp_path), "--timeout", "150", "--wait-timeout", "20"],
                       capture_output=True, text=True, timeout=200, cwd=ROOT)
    result = json.loads((tmp_path / "netns_summary.json").read_text()) if r.returncode in (0, 1) else {}
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout}\n{r.stderr[-2000:]}"
    assert result["status"] == "ok" and result["secure"] is True
    assert result["digest_netns"] == result["digest_inproc"], result
    assert result["messages"]["rejected"] == 0
    sec = result["security"]
    assert sec["router-a"]["rc"] == 0 and sec["router-b"]["rc"] == 0, sec
    assert sec["router-a"]["denied"] == 0 and sec["router-b"]["denied"] == 0, sec
    keys_b = {p.name for p in (tmp_path / "pki-b").glob("*.key")}
    assert "router-b.key" in keys_b and "agent-3.key" in keys_b
    assert not keys_b & {"world.key", "leaders.key", "router-a.key", "ca.key"}
    assert "tls/10.231.0.1:7447" in (tmp_path / "logs" / "router-b.log").read_text()
    _assert_nothing_left(run_id)


@pytest.mark.timeout(240)
def test_ctrl_c_stops_every_node_and_deletes_the_namespaces(tmp_path: Path, run_id: str) -> None:
    _need_root()
    demo = subprocess.Popen([sys.executable, str(DEMO), "--duration", "300", "--run-id", run_id, "--out", str(tmp_path),
                             "--timeout", "150"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                            start_new_session=True, preexec_fn=sigint_as_in_a_terminal)
    try:
        world_log = tmp_path / "logs" / "world.log"
        deadline = time.monotonic() + 60
        while not (world_log.exists() and "start:" in world_log.read_text()):
            assert demo.poll() is None, demo.communicate(timeout=10)
            assert time.monotonic() < deadline, "timed out waiting for the world's start"
            time.sleep(0.1)  # polling interval of a bounded wait
        assert len(_namespaces(f"corral-{run_id}-")) == 2
        assert len(_procs(run_id, exclude=(demo.pid,))) == 12  # world, leaders, 10 agents
        demo.send_signal(signal.SIGINT)  # what Ctrl-C in the terminal does
        _, err = demo.communicate(timeout=100)  # ~20 s normally; a loaded machine once took over 60 s
    finally:
        if demo.poll() is None:  # an assertion failed above: let the demo clean up, SIGKILL only as a last resort
            demo.terminate()
            try:
                demo.wait(timeout=30)
            except subprocess.TimeoutExpired:
                demo.kill()
                demo.wait(timeout=10)
    assert demo.returncode == 130, err
    assert b"interrupted" in err
    _assert_nothing_left(run_id)
