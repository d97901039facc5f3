"""The process loops (world, leaders, agents, supervision) on an in-memory bus: no Zenoh, no processes.

Every loop runs in a thread of this test on one :class:`runtime.memory.MemoryHub`, through
the same entry points (``run_world``, ``run_leaders``, ``run_agent``) the processes use.
"""

from __future__ import annotations

import threading
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agent.process.node import run_agent
from corral.inproc import run_inproc
from runtime.bus import BusConf
from runtime.conf import NodeConf, RunOptions
from runtime.memory import MemoryHub
from runtime.metrics import digest_of
from wire.codec import Codec
from wire.keys import agent_proc
from wire.messages import CtlMsg, ReportMsg, TickMsg
from wire.overrides import with_overrides
from wire.scenario import Scenario, load_scenario
from world.leaders import run_leaders
from world.node import run_world
from world.supervision import ABORTED_LOST

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "scenarios" / "paper.toml"
JOIN_S = 120.0


def small(duration_s: float = 1.0) -> Scenario:
    return with_overrides(load_scenario(PAPER), filter="ob-cbf", duration_s=duration_s)


class Swarm:
    """Every node of a run as a thread on one hub; ``codes`` holds each one's exit status."""

    def __init__(self, sc: Scenario, tmp: Path, opts: RunOptions = RunOptions(wait_timeout_s=20.0)) -> None:
        self.sc, self.tmp = sc, tmp
        path = tmp / "scenario.resolved.json"
        path.write_bytes(msgspec.json.encode(sc))
        self.conf = NodeConf(scenario=str(path), run_id="mem", bus=BusConf(), options=opts, validate=False,
                             report_dir=str(tmp / "reports"))
        self.hub = MemoryHub()
        self.buses = {}
        self.codes: dict[str, int] = {}
        self.threads: list[threading.Thread] = []

    def _start(self, name: str, fn) -> None:  # noqa: ANN001
        bus = self.buses[name] = self.hub.bus(name)

        def body() -> None:
            try:
                self.codes[name] = fn(bus)
            finally:
                bus.close()  # the process is gone: its tokens vanish

        t = threading.Thread(target=body, name=name, daemon=True)
        self.threads.append(t)
        t.start()

    def start(self, skip: tuple[str, ...] = ()) -> None:
        sc, conf = self.sc, self.conf
        expect = [agent_proc(f) for f in sc.follower_ids] + ["leaders"]
        self._start("world", lambda b: run_world(conf, sc, expect, self.tmp, bus=b))
        self._start("leaders", lambda b: run_leaders(conf, sc, sc.leader_ids, bus=b))
        for fid in sc.follower_ids:
            if agent_proc(fid) not in skip:
                self._start(agent_proc(fid), lambda b, fid=fid: run_agent(conf, fid, bus=b))

    def join(self) -> None:
        for t in self.threads:
            t.join(JOIN_S)
            assert not t.is_alive(), f"{t.name} did not finish within {JOIN_S} s"

    def wait_tick(self, k: int, timeout_s: float = 30.0) -> None:
        """Block until the world has published tick ``k`` (pings on the tick key do not count)."""
        seen = threading.Event()
        codec = Codec()

        def on_tick(key: str, data: bytes) -> None:
            msg = codec.decode(data, (TickMsg, CtlMsg), key)
            if isinstance(msg, TickMsg) and msg.hdr.seq >= k:
                seen.set()

        sub = self.hub.bus("watch").subscribe("corral/mem/world/tick", on_tick)
        try:
            assert seen.wait(timeout_s), f"no tick {k} within {timeout_s} s"
        finally:
            sub.undeclare()

    def reports(self) -> dict[str, ReportMsg]:
        codec = Codec(max_bytes=64 << 20)
        out = {}
        for p in (self.tmp / "reports").glob("*.msgpack"):
            rep = codec.decode(p.read_bytes(), ReportMsg, str(p))
            assert rep is not None
            out[rep.proc] = rep
        return out


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory) -> tuple[Swarm, dict]:
    sc = small(1.0)
    swarm = Swarm(sc, tmp_path_factory.mktemp("mem"))
    swarm.start()
    swarm.join()
    return swarm, run_inproc(sc).summary


def test_lockstep_on_the_memory_bus_is_the_inproc_run(lockstep_run) -> None:
    swarm, ref = lockstep_run
    assert all(code == 0 for code in swarm.codes.values()), swarm.codes
    reps = swarm.reports()
    world = reps["world"]
    agents = [reps[agent_proc(f)] for f in swarm.sc.follower_ids]
    digest = digest_of(np.asarray(world.final_q), np.asarray(world.final_dq),
                       *[np.asarray(a.state_vector) for a in agents])
    assert digest == ref["digest"]
    assert world.body["violations"] == ref["violations"]


def test_lockstep_recording_is_the_inproc_recording(lockstep_run, tmp_path) -> None:
    """The one tick core: the world's timeseries.npz has the in-process keys and bits."""
    swarm, _ = lockstep_run
    mem = np.load(swarm.tmp / "timeseries.npz")
    ref = run_inproc(swarm.sc).series
    assert sorted(mem.files) == sorted(ref)
    for key in ref:
        assert np.array_equal(mem[key], ref[key]), key


def test_handshake_waits_for_every_expected_process(tmp_path) -> None:
    """A world whose expected processes never show up does not start: it fails naming them all."""
    sc = small(0.2)
    swarm = Swarm(sc, tmp_path, RunOptions(wait_timeout_s=0.3))
    expect = [agent_proc(f) for f in sc.follower_ids] + ["leaders"]
    swarm._start("world", lambda b: run_world(swarm.conf, sc, expect, tmp_path, bus=b))
    swarm.join()
    assert swarm.codes["world"] == 1
    world = swarm.reports()["world"]
    assert world.status == "failed" and "not ready" in world.reason
    assert all(name in world.reason for name in expect)
    assert world.body["ticks_done"] == 0


def test_a_lost_follower_is_braked_then_the_lockstep_run_aborts(tmp_path) -> None:
    sc = small(4.0)
    # ten followers build their filters in threads of one process (the GIL): under load that alone
    # takes more than the 9 s the world's handshake allows with 3.0
    swarm = Swarm(sc, tmp_path, RunOptions(wait_timeout_s=10.0))
    victim = agent_proc(sc.follower_ids[0])
    swarm.start()
    swarm.wait_tick(20)  # then the victim's process vanishes (its token goes, its puts stop)
    swarm.buses[victim].close()
    swarm.join()
    assert swarm.codes["world"] == ABORTED_LOST
    world = swarm.reports()["world"]
    assert world.status == "aborted" and victim in world.reason
    assert world.body["safe_behaviour"]["brake_ticks"] >= 1
    assert str(sc.follower_ids[0]) in world.body["safe_behaviour"]["lost"]
    # everybody else leaves with 0 (stopped by the abort), not by a timeout
    others = {n: c for n, c in swarm.codes.items() if n not in ("world", victim)}
    assert all(c == 0 for c in others.values()), others


def test_an_abort_stops_every_loop_with_status_zero(tmp_path) -> None:
    from runtime.node import Node

    sc = small(30.0)
    swarm = Swarm(sc, tmp_path)
    swarm.start()
    launcher = Node("launcher", "mem", swarm.hub.bus("launcher"))
    swarm.wait_tick(5)
    launcher.ctl("abort", "test says stop")
    swarm.join()
    assert all(c == 0 for c in swarm.codes.values()), swarm.codes
    reps = swarm.reports()
    assert reps["world"].status == "aborted" and "test says stop" in reps["world"].reason
    assert reps["world"].body["ticks_done"] < round(30.0 / sc.run.control_period_s)


@pytest.mark.slow  # ~6 s: ten followers' set-up twice (here and in the in-process reference)
def test_several_followers_in_one_process_share_its_bus(tmp_path) -> None:
    """``corral agent --id 1 --id 2 ...`` (``--agents-per-process``): the followers of one process on one
    shared bus, each its own node, give the in-process run's digest; each reports under its own name."""
    from agent.process.node import run_agents

    sc = small(0.6)
    swarm = Swarm(sc, tmp_path)
    ids = sc.follower_ids
    groups = [ids[:4], ids[4:]]
    swarm.start(skip=tuple(agent_proc(f) for f in ids))
    for g in groups:
        swarm._start(f"group-{g[0]}", lambda b, g=g: run_agents(swarm.conf, g, bus=b))
    swarm.join()
    assert all(code == 0 for code in swarm.codes.values()), swarm.codes
    reps = swarm.reports()
    world = reps["world"]
    agents = [reps[agent_proc(f)] for f in ids]
    assert [a.stats["agents_in_process"] for a in agents] == [float(len(g)) for g in groups for _ in g]
    digest = digest_of(np.asarray(world.final_q), np.asarray(world.final_dq),
                       *[np.asarray(a.state_vector) for a in agents])
    assert digest == run_inproc(sc).summary["digest"]


def test_a_follower_failing_in_a_running_realtime_run_leaves_it_alone(tmp_path, monkeypatch) -> None:
    """A follower that fails once the realtime run is going (a restart that gets no measurement, say)
    ends alone: the world brakes its plant and the others finish the run.  (In lockstep it aborts the
    run: the test above.)  Otherwise a 1 h soak can lose its whole run to one such restart."""
    import agent.process.node as agent_node
    from agent.process.loop import AgentLoop
    from runtime.node import Stop

    sc = small(3.0)
    victim_id = sc.follower_ids[0]

    class FailingAfterStart(AgentLoop):
        def _run_realtime(self, t0_wall: float) -> None:
            if self.id == victim_id:
                raise Stop(f"agent {self.id}: no measurement after tick -1 within 20 s", 1)
            super()._run_realtime(t0_wall)

    monkeypatch.setattr(agent_node, "AgentLoop", FailingAfterStart)
    swarm = Swarm(sc, tmp_path, RunOptions(clock="realtime", wait_timeout_s=20.0))
    swarm.start()
    swarm.join()
    victim = agent_proc(victim_id)
    assert swarm.codes[victim] == 1
    world = swarm.reports()["world"]
    assert world.status == "ok", world.reason  # not "aborted by agent-..."
    assert world.body["ticks_done"] == round(3.0 / sc.run.control_period_s)
    assert str(victim_id) in world.body["safe_behaviour"]["lost"]  # its plant was braked
    assert all(c == 0 for n, c in swarm.codes.items() if n != victim), swarm.codes


def test_every_realtime_loop_leaves_sched_fifo_after_its_last_tick(tmp_path, monkeypatch) -> None:
    """After its last tick a process works on its report, the collector and its session; under SCHED_FIFO
    that work ran ahead of the followers still at their last tick and made them miss it (the
    misses of a 120 s rt50 run were then almost all the last tick, up to 86 ms late).  Every loop goes
    back to the normal policy once its last tick is done, and its report still says what it ran at.
    The policy calls are faked: this test process must not run under SCHED_FIFO."""
    import runtime.loop as rt_loop
    from agent.process.loop import AgentLoop

    monkeypatch.setattr(rt_loop, "set_realtime_priority", lambda p: f"SCHED_FIFO:{p}" if p > 0 else "SCHED_OTHER")
    left: dict[str, int] = {}
    dropped: list[int] = []  # how many loops had left when the policy was dropped
    monkeypatch.setattr(rt_loop, "drop_realtime_priority", lambda: dropped.append(len(left)))
    leave = rt_loop.NodeLoop.leave_realtime

    def recording_leave(self: rt_loop.NodeLoop) -> None:
        left[threading.current_thread().name] = self.k
        leave(self)

    monkeypatch.setattr(rt_loop.NodeLoop, "leave_realtime", recording_leave)
    checkpoints: list[tuple[int, int]] = []
    monkeypatch.setattr(AgentLoop, "checkpoint", lambda self: checkpoints.append((self.id, self.k)) or True)
    sc = small(3.0)
    n = round(3.0 / sc.run.control_period_s)
    swarm = Swarm(sc, tmp_path, RunOptions(clock="realtime", rt_priority=5, wait_timeout_s=20.0))
    swarm.start()
    swarm.join()
    assert all(c == 0 for c in swarm.codes.values()), swarm.codes
    agents = [agent_proc(f) for f in sc.follower_ids]
    # every loop left once; the world after all its ticks (a follower behind may be stopped before its last)
    assert sorted(left) == sorted(["world", "leaders", *agents]) and left["world"] == n
    # these loops share one process (this test's): its policy is dropped once, when the last one left
    assert dropped == [len(agents) + 2]
    reps = swarm.reports()
    assert reps["world"].stats["rt_priority"] == 6.0  # the clock above the followers
    assert all(reps[a].stats["rt_priority"] == 5.0 for a in agents)
    # the followers' checkpoints spread over the 5 s between two (250 ticks): each at its own offset (a
    # follower behind its schedule skips ticks, and with them maybe its checkpoint: a subset, not all)
    every = round(5.0 / sc.run.control_period_s)
    offsets = {f: i * every // len(sc.follower_ids) for i, f in enumerate(sc.follower_ids)}
    assert set(checkpoints) <= {(f, o) for f, o in offsets.items() if o < n} and len(checkpoints) >= 3
