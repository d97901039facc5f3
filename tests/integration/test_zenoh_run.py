"""The swarm as real processes on 127.0.0.1: determinism, realtime, garbage, a killed agent.

Every wait is bounded and waits for a condition (a bus message, a process
state), never a fixed sleep.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import zenoh

from corral.inproc import run_inproc
from corral.launcher import LaunchConf, launch
from netem.schedule import due_tick
from runtime.bus import BusConf, free_port, open_session
from runtime.conf import RunOptions
from wire.codec import Codec, encode
from wire.keys import Keys
from wire.messages import CtlMsg, Header, StateMsg
from wire.overrides import with_overrides
from wire.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper.toml"


def scenario(duration_s: float) -> Scenario:
    return with_overrides(load_scenario(PAPER), duration_s=duration_s)


def run(out: Path, duration_s: float, **kw) -> dict | None:
    run_id, port = kw.pop("run_id", None), kw.pop("port", None)
    launch_kw = {k: kw.pop(k) for k in ("timeout_s", "log_level", "viewer", "viewer_url") if k in kw}
    conf = LaunchConf(options=RunOptions(**kw), **launch_kw)
    return launch(scenario(duration_s), conf, str(PAPER), out, quiet=True, run_id=run_id, port=port)


def assert_no_orphans(summary: dict) -> None:
    for name, proc in summary["processes"].items():
        pid = proc["pid"]
        alive = psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        assert not alive, f"{name} (pid {pid}) still running"


class Watcher:
    """A test-side bus session: follows the world's progress, can publish anything."""

    def __init__(self, run_id: str, port: int) -> None:
        self.keys = Keys(run_id)
        self.session = open_session(BusConf(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
        self.tick = -1
        self.cond = threading.Condition()
        codec = Codec()

        def on_ctl(sample: zenoh.Sample) -> None:
            msg = codec.decode(sample.payload.to_bytes(), CtlMsg)
            if msg is not None and msg.what == "progress":
                with self.cond:
                    self.tick = max(self.tick, msg.hdr.seq)
                    self.cond.notify_all()

        self.sub = self.session.declare_subscriber(self.keys.ctl("world"), on_ctl)
        self.alive: set[str] = set()

        def on_alive(sample: zenoh.Sample) -> None:
            with self.cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.alive.add(Keys.last_chunk(str(sample.key_expr)))
                self.cond.notify_all()

        self.live = self.session.liveliness().declare_subscriber(self.keys.all_alive, on_alive, history=True)

    def wait_linked(self, procs: set[str], timeout_s: float) -> None:
        """Until this session sees the tokens of ``procs`` (gossip has linked it to them)."""
        with self.cond:
            assert self.cond.wait_for(lambda: procs <= self.alive, timeout_s), f"not linked to {procs - self.alive}"

    def wait_tick(self, k: int, timeout_s: float) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: self.tick >= k, timeout_s), f"no progress to tick {k} (at {self.tick})"

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        self.live.undeclare()
        self.sub.undeclare()
        self.session.close()


def agent_process(run_id: str, agent_id: int) -> psutil.Process:
    """The OS process of follower ``agent_id`` in run ``run_id`` (found by its command line)."""
    return next(p for p in psutil.process_iter(["cmdline"])
                if run_id in (p.info["cmdline"] or []) and "agent" in p.info["cmdline"]
                and p.info["cmdline"][p.info["cmdline"].index("--id") + 1] == str(agent_id))


def in_thread(fn, *args, **kw) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def target() -> None:
        box["summary"] = fn(*args, **kw)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, box


@pytest.fixture(scope="module")
def lockstep_2s(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("lockstep")
    summary = run(out, 2.0)
    assert summary is not None, (out / "logs" / "world.log").read_text()
    return summary, out


@pytest.mark.timeout(180)
def test_lockstep_digest_equals_inproc(lockstep_2s) -> None:
    summary, out = lockstep_2s
    ref = run_inproc(scenario(2.0)).summary
    assert summary["digest"] == ref["digest"]
    assert summary["steps"] == ref["steps"] == round(2.0 / scenario(2.0).run.control_period_s)
    assert summary["min_s"] == ref["min_s"]
    assert summary["containment_error"] == ref["containment_error"]
    assert summary["qp"]["modes"] == ref["qp"]["modes"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["digest"] == ref["digest"] and on_disk["transport"] == "zenoh"
    m = summary["messages"]
    assert m["rejected"] == 0 and m["dropped"] == 0 and m["delivered"] > 0
    assert m["sent"] >= m["delivered"]
    assert all(p["rc"] == 0 and p["status"] == "ok" for p in summary["processes"].values())
    assert {f"agent-{i}" for i in range(1, 11)} | {"world", "leaders"} == set(summary["processes"])
    assert (out / "logs" / "agent-3.log").stat().st_size > 0 and (out / "timeseries.npz").exists()
    assert_no_orphans(summary)


@pytest.mark.timeout(300)
def test_lockstep_recording_is_bit_identical_to_inproc(tmp_path) -> None:
    """20 simulated seconds: the world process and the in-process runner share one tick core, so
    timeseries.npz has the same keys and the same bits (not only the same digest)."""
    summary = run(tmp_path, 20.0)
    assert summary is not None, (tmp_path / "logs" / "world.log").read_text()
    ref = run_inproc(scenario(20.0)).series
    got = np.load(tmp_path / "timeseries.npz")
    assert sorted(got.files) == sorted(ref)
    for key, want in ref.items():
        assert got[key].dtype == want.dtype and np.array_equal(got[key], want), key
    assert len(got["t"]) == round(20.0 / scenario(20.0).run.control_period_s) // 10


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_two_lockstep_runs_same_digest(lockstep_2s, tmp_path) -> None:
    again = run(tmp_path, 2.0)
    assert again is not None
    assert again["digest"] == lockstep_2s[0]["digest"]


@pytest.mark.timeout(180)
def test_measured_delays_match_schedule(lockstep_2s) -> None:
    summary, out = lockstep_2s
    data = np.load(out / "delays.npz")
    rows = data["delays"]
    dt = scenario(2.0).run.control_period_s
    assert len(rows) > 500
    want = np.array([(due_tick(int(seq), conf, dt) - seq) * dt for _, _, seq, conf, _, _ in rows])
    assert np.array_equal(rows[:, 4], want)  # released exactly at the due tick of the schedule
    err = rows[:, 4] - rows[:, 3]  # experienced - configured T(t), simulated seconds
    assert err.min() >= -1e-12
    assert err[rows[:, 3] >= dt].max() < dt + 1e-12  # quantisation to the control grid, at most one period
    assert summary["delays"]["tick_err_max_s"] <= dt + 1e-12


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_realtime_speed_10_keeps_s_positive(tmp_path) -> None:
    summary = run(tmp_path, 3.0, clock="realtime", speed=10.0)
    assert summary is not None
    assert summary["clock"] == "realtime" and summary["steps"] == round(3.0 / scenario(3.0).run.control_period_s)
    assert summary["violations"] == 0, summary["violating_pairs"]
    assert summary["min_s"]["overall"] > 0
    # the run-level count is the sum of every process's own count
    per_proc = sum(p["counters"].get("deadline_misses", 0) for p in summary["processes"].values())
    assert summary["deadline_misses"] == per_proc and summary["loop_jitter_us"]["p99_max"] is not None
    assert_no_orphans(summary)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_garbage_on_agent_keys_is_rejected_and_nothing_stalls(tmp_path) -> None:
    run_id, port = "garbage", free_port()
    duration_s = 10.0
    n = round(duration_s / scenario(duration_s).run.control_period_s)
    th, box = in_thread(run, tmp_path, duration_s, run_id=run_id, port=port)
    w = Watcher(run_id, port)
    try:
        w.wait_linked({"agent-4", "agent-6", "agent-8", "world"}, 60.0)
        nan_state = encode(StateMsg(Header("evil", 1, 150, time.time()), 3, [math.nan, 0.0], [0.0, 0.0], [0.0, 0.0]))
        garbage = [nan_state, b'{"not": "msgpack of a message"}', os.urandom(10 * 1024 * 1024)]
        for k in range(100, n - 100, 100):  # a few rounds: the mesh links of this session form while it runs
            w.wait_tick(k, 90.0)
            for payload in garbage:
                w.put(w.keys.agent_state(3), payload)  # received by agents 4, 6 and 8
                w.put(w.keys.agent_cmd(3), payload)  # received by the world
    finally:
        th.join(150)
        w.close()
    summary = box.get("summary")
    assert summary is not None, "the run failed or stalled"
    ref = run_inproc(scenario(duration_s)).summary
    assert summary["digest"] == ref["digest"]  # nothing reached a controller
    procs = summary["processes"]
    for name in ("agent-4", "agent-6", "agent-8"):
        c = procs[name]["counters"]
        assert c["rejected_nonfinite"] >= 1 and c["rejected_oversize"] >= 1, (name, c)
        assert c["rejected_schema"] + c["rejected_malformed"] >= 1, (name, c)
    c = procs["world"]["counters"]  # a state on a command key is the wrong kind there
    assert c["rejected_kind"] >= 1 and c["rejected_oversize"] >= 1 and c["rejected_schema"] + c["rejected_malformed"] >= 1
    assert summary["messages"]["rejected"] == sum(p["counters"].get("rejected", 0) for p in procs.values()) >= 12
    assert procs["agent-1"]["counters"]["rejected"] == 0  # not subscribed to agent 3
    assert_no_orphans(summary)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_killed_agent_is_named_braked_and_everyone_else_exits(tmp_path, capfd) -> None:
    run_id, port = "kill", free_port()
    th, box = in_thread(run, tmp_path, 60.0, run_id=run_id, port=port)
    w = Watcher(run_id, port)
    try:
        w.wait_tick(200, 90.0)
        agent_process(run_id, 3).kill()
    finally:
        th.join(90)
        w.close()
    assert not th.is_alive()
    assert box["summary"] is None  # the launcher exits non-zero
    err = capfd.readouterr().err
    assert "agent-3" in err and "SIGKILL" in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    context = {n: (p["rc"], p["status"], p["reason"]) for n, p in summary["processes"].items()}
    assert summary["status"] == "failed" and "agent-3" in summary["failure"] and "SIGKILL" in summary["failure"]
    assert summary["safe_behaviour"]["lost"] == {"3": pytest.approx(summary["steps"], abs=2)}, context
    assert summary["safe_behaviour"]["brake_ticks"] >= 1, context
    procs = summary["processes"]
    assert procs["agent-3"]["rc"] == -9
    for name, p in procs.items():
        if name == "world":
            assert p["rc"] == 3 and "agent-3 lost" in p["reason"], context
        elif name != "agent-3":
            assert p["rc"] == 0, (name, context)
            assert p["status"] in ("ok", "aborted")
    assert_no_orphans(summary)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_lockstep_digest_beyond_one_path_block(tmp_path, monkeypatch) -> None:
    """More than one 2048-tick path block: the reference must not keep views into PathSet's reused table."""
    import wire.paths as core

    duration_s = round(1.1 * core.PathSet.BLOCK * scenario(1.0).run.control_period_s, 2)
    summary = run(tmp_path, duration_s)
    assert summary is not None
    at_tick = core.PathSet.at_tick
    monkeypatch.setattr(core.PathSet, "at_tick", lambda self, k: tuple(a.copy() for a in at_tick(self, k)))
    ref = run_inproc(scenario(duration_s)).summary
    assert summary["digest"] == ref["digest"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_lockstep_with_netem_impairments_equals_inproc(tmp_path) -> None:
    """Loss, duplication, reordering and jitter are seeded: still bit-exact."""
    from netem.link import Impairments

    summary = run(tmp_path, 3.0, loss=0.05, duplicate=0.05, reorder=0.05, jitter_ms=20.0)
    assert summary is not None
    ref = run_inproc(scenario(3.0), imp=Impairments(loss=0.05, duplicate=0.05, reorder=0.05, jitter_s=0.02)).summary
    assert summary["digest"] == ref["digest"]
    assert summary["messages"]["dropped"] > 0 and summary["messages"]["duplicated"] > 0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_killed_agent_realtime_world_brakes_until_stopped(tmp_path, capfd) -> None:
    run_id, port = "killrt", free_port()
    th, box = in_thread(run, tmp_path, 60.0, run_id=run_id, port=port, clock="realtime", speed=1.0)
    w = Watcher(run_id, port)
    try:
        w.wait_tick(200, 90.0)
        agent_process(run_id, 3).kill()
    finally:
        th.join(120)
        w.close()
    assert box["summary"] is None
    assert "agent-3" in capfd.readouterr().err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "SIGKILL" in summary["failure"] and summary["safe_behaviour"]["brake_ticks"] >= 1
    assert all(p["rc"] == 0 for n, p in summary["processes"].items() if n != "agent-3"), summary["processes"]
    assert_no_orphans(summary)


REFERENCE = ROOT / "tests" / "data" / "reference.toml"


def test_the_reference_filter_over_zenoh_gives_the_in_process_digest(tmp_path: Path) -> None:
    """The default filter (virtual targets, committed plans, the tracking law) as processes on
    127.0.0.1 in lockstep: the same bits as in one process, and no violation on a certified scenario."""
    sc = load_scenario(REFERENCE)
    assert sc.safety.filter == "reference"
    ref = run_inproc(sc)
    summary = launch(sc, LaunchConf(options=RunOptions()), str(REFERENCE), tmp_path / "z", quiet=True)
    assert summary is not None
    assert summary["digest"] == ref.summary["digest"]
    assert summary["violations"] == 0 and ref.summary["violations"] == 0
    assert ref.summary["qp"]["modes"].get("plan", 0) > 0  # plans were committed along the way
    assert_no_orphans(summary)
