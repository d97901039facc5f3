"""Random bytes on every bus key (issue 10): each is a counted rejection of the receiving node,
nothing else changes, and a whole lockstep run with garbage on every key gives the digest of the
clean in-process run.

In-memory bus (``runtime.memory``), the processes' own loops: the agent's and the world's
``handle`` (what their main loops call for every inbound sample), then a whole swarm as threads.
"""

from __future__ import annotations

import os
import threading
from datetime import timedelta
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.process.loop import AgentLoop
from agent.process.node import run_agent
from corral.inproc import run_inproc
from runtime.bus import BusConf
from runtime.conf import NodeConf, RunOptions
from runtime.memory import MemoryHub
from runtime.metrics import digest_of
from runtime.node import Node
from wire.codec import Codec, encode
from wire.keys import agent_proc
from wire.messages import Header, ReportMsg, StateMsg
from wire.overrides import with_overrides
from wire.scenario import load_scenario
from world.leaders import run_leaders
from world.loop import WorldLoop
from world.node import run_world

CROSSING = Path(__file__).resolve().parents[2] / "data" / "crossing.toml"
JOIN_S = 120.0


def short(duration_s: float):  # noqa: ANN201
    return with_overrides(load_scenario(CROSSING), duration_s=duration_s)


GARBAGE = st.binary(max_size=120) | st.sampled_from([
    b"", b"\xc1", b"\x80", msgspec.msgpack.encode({"kind": "state"}), msgspec.msgpack.encode([1, 2, 3]),
    encode(StateMsg(Header("agent-2", 1, 5, 0.0), 2, [float("nan"), 0.0], [0.0, 0.0], [0.0, 0.0])),
])


@pytest.fixture(scope="module")
def loops():  # noqa: ANN201
    sc = short(1.0)
    hub = MemoryHub()
    agent = AgentLoop(Node("agent-1", "g", hub.bus("agent-1")), sc, 1, RunOptions())
    world = WorldLoop(Node("world", "g", hub.bus("world")), sc, RunOptions(), ["agent-1", "agent-2", "leaders"], None)
    return sc, agent, world


@settings(max_examples=80, deadline=timedelta(seconds=5), derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=GARBAGE, target=st.sampled_from(["agent-state", "agent-tick", "agent-ctl", "world-cmd", "world-ctl"]))
def test_garbage_into_a_nodes_inbound_path_is_one_counted_rejection(loops, data: bytes, target: str) -> None:
    sc, agent, world = loops
    keys = agent.node.keys
    tag, key, loop = {
        "agent-state": ("state", keys.agent_state(2), agent),  # follower 2 is an in-neighbour of 1
        "agent-tick": ("tick", keys.tick, agent),
        "agent-ctl": ("ctl", keys.ctl("world"), agent),
        "world-cmd": ("cmd", keys.agent_cmd(2), world),
        "world-ctl": ("ctl", keys.ctl("agent-2"), world),
    }[target]
    codec = loop.node.codec
    before = codec.total_rejected
    taken = []
    agent.inbox.line.push = lambda *a, **k: taken.append(a)  # what a state message that got through would do
    loop.handle(tag, key, data)
    assert codec.total_rejected == before + 1, (target, data, codec.counts())
    assert agent.tick is None and world.cmds == {} and taken == []  # nothing was taken as input


def test_garbage_on_every_key_during_a_run_changes_nothing(tmp_path: Path) -> None:
    """A 0.5 s lockstep run of the crossing scenario with random bytes put on every key of the run
    while it goes: the digest is the clean in-process run's, and the receivers counted rejections."""
    sc = short(0.5)
    path = tmp_path / "scenario.resolved.json"
    path.write_bytes(msgspec.json.encode(sc))
    conf = NodeConf(scenario=str(path), run_id="gb", bus=BusConf(), options=RunOptions(wait_timeout_s=20.0),
                    validate=False, report_dir=str(tmp_path / "reports"))
    hub = MemoryHub()
    codes: dict[str, int] = {}
    expect = [agent_proc(f) for f in sc.follower_ids] + ["leaders"]
    bodies = {"world": lambda b: run_world(conf, sc, expect, tmp_path, bus=b),
              "leaders": lambda b: run_leaders(conf, sc, sc.leader_ids, bus=b)}
    for fid in sc.follower_ids:
        bodies[agent_proc(fid)] = lambda b, fid=fid: run_agent(conf, fid, bus=b)
    threads = []
    for name, fn in bodies.items():
        bus = hub.bus(name)

        def body(fn=fn, bus=bus, name=name) -> None:  # noqa: ANN001
            try:
                codes[name] = fn(bus)
            finally:
                bus.close()

        threads.append(threading.Thread(target=body, name=name, daemon=True))
    keys = Node("evil", "gb", hub.bus("evil")).keys
    targets = [keys.tick, keys.ctl("world"), keys.ctl("launcher"), keys.ctl("leaders")]
    for fid in sc.follower_ids:
        targets += [keys.agent_state(fid), keys.agent_cmd(fid), keys.ctl(agent_proc(fid))]
    targets += [keys.leader_state(lid) for lid in sc.leader_ids]
    evil = hub.bus("evil2")
    pubs = [evil.publisher(k) for k in targets]
    stop = threading.Event()
    rng = np.random.default_rng(0)

    def inject() -> None:
        while not stop.is_set():
            for put in pubs:
                put(os.urandom(int(rng.integers(0, 64))))
            stop.wait(0.01)

    for t in threads:
        t.start()
    injector = threading.Thread(target=inject, daemon=True)
    injector.start()
    try:
        for t in threads:
            t.join(JOIN_S)
            assert not t.is_alive(), f"{t.name} did not finish within {JOIN_S} s"
    finally:
        stop.set()
        injector.join(5.0)
    assert all(c == 0 for c in codes.values()), codes
    codec = Codec(max_bytes=64 << 20)
    reps = {}
    for p in (tmp_path / "reports").glob("*.msgpack"):
        rep = codec.decode(p.read_bytes(), ReportMsg, str(p))
        assert rep is not None
        reps[rep.proc] = rep
    world = reps["world"]
    agents = [reps[agent_proc(f)] for f in sc.follower_ids]
    digest = digest_of(np.asarray(world.final_q), np.asarray(world.final_dq), *[np.asarray(a.state_vector) for a in agents])
    assert digest == run_inproc(sc).summary["digest"]
    for rep in [world, *agents]:
        assert rep.counters["rejected"] > 0, (rep.proc, rep.counters)
