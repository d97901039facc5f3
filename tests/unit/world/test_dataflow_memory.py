"""The run's dataflow table (runtime.dataflow) against what the loops do on an in-memory bus.

Every node of a short run (world, leaders, every follower) runs in a thread on one hub whose
buses log each publisher declared, each put, each subscription, token and token watch of their
participant.  For each process, what it did must be its row of the table, and every put and
subscription must be allowed by the router's access control generated from the table (read by
an evaluator written independently of :func:`runtime.acl.acl_config`, the one of test_acl).
"""

from __future__ import annotations

import threading
from collections import defaultdict
from pathlib import Path
from typing import Callable

import msgspec
import pytest

from agent.process.node import run_agent
from runtime.acl import acl_config
from runtime.bus import BusConf
from runtime.conf import NodeConf, RunOptions
from runtime.dataflow import dataflow
from runtime.memory import MemoryBus, MemoryHub
from wire.keys import Keys, agent_proc, key_matches
from wire.overrides import with_overrides
from wire.scenario import Scenario, load_scenario
from world.leaders import run_leaders
from world.node import run_world

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "scenarios" / "paper.toml"
RUN = "flow"
JOIN_S = 120.0


class LoggingBus(MemoryBus):
    """A participant of the hub that logs what it declares and puts."""

    def __init__(self, hub: MemoryHub, owner: int, name: str) -> None:
        super().__init__(hub, owner, name)
        self.declared: set[str] = set()
        self.puts: set[str] = set()
        self.subs: set[str] = set()
        self.tokens: set[str] = set()
        self.watches: set[str] = set()

    def publisher(self, key: str, drop: bool = False) -> Callable[[bytes], None]:
        self.declared.add(key)
        put = super().publisher(key, drop)

        def logged(data: bytes) -> None:
            self.puts.add(key)
            put(data)

        return logged

    def subscribe(self, key, callback):  # noqa: ANN001, ANN201
        self.subs.add(key)
        return super().subscribe(key, callback)

    def subscribe_polled(self, key, capacity):  # noqa: ANN001, ANN201
        self.subs.add(key)
        return super().subscribe_polled(key, capacity)

    def declare_token(self, key):  # noqa: ANN001, ANN201
        self.tokens.add(key)
        return super().declare_token(key)

    def watch_tokens(self, key, callback):  # noqa: ANN001, ANN201
        self.watches.add(key)
        return super().watch_tokens(key, callback)


def swarm_run(sc: Scenario, tmp: Path, opts: RunOptions) -> dict[str, LoggingBus]:
    """Every node of ``sc`` as a thread on one hub, to the end of the run; each one's logging bus."""
    path = tmp / "scenario.resolved.json"
    path.write_bytes(msgspec.json.encode(sc))
    conf = NodeConf(scenario=str(path), run_id=RUN, bus=BusConf(), options=opts, validate=False,
                    report_dir=str(tmp / "reports"))
    hub = MemoryHub()
    buses: dict[str, LoggingBus] = {}
    codes: dict[str, int] = {}
    threads = []
    expect = [agent_proc(f) for f in sc.follower_ids] + ["leaders"]
    bodies = {"world": lambda b: run_world(conf, sc, expect, tmp, bus=b),
              "leaders": lambda b: run_leaders(conf, sc, sc.leader_ids, bus=b)}
    bodies.update({agent_proc(f): (lambda b, f=f: run_agent(conf, f, bus=b)) for f in sc.follower_ids})
    for i, (name, fn) in enumerate(bodies.items()):
        bus = buses[name] = LoggingBus(hub, 1000 + i, name)

        def body(fn=fn, bus=bus, name=name) -> None:  # noqa: ANN001
            try:
                codes[name] = fn(bus)
            finally:
                bus.close()

        t = threading.Thread(target=body, name=name, daemon=True)
        threads.append(t)
        t.start()
    for t in threads:
        t.join(JOIN_S)
        assert not t.is_alive(), f"{t.name} did not finish within {JOIN_S} s"
    assert all(c == 0 for c in codes.values()), codes
    return buses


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


@pytest.fixture(scope="module", params=["lockstep", "realtime"])
def run(request, tmp_path_factory) -> tuple[Scenario, dict[str, LoggingBus]]:
    sc = with_overrides(load_scenario(PAPER), duration_s=0.2)
    opts = RunOptions(clock=request.param, wait_timeout_s=20.0)
    return sc, swarm_run(sc, tmp_path_factory.mktemp(request.param), opts)


def test_each_process_does_its_row_of_the_table(run) -> None:
    sc, buses = run
    table = dataflow(sc, RUN)
    for proc, bus in buses.items():
        row = table[proc]
        assert bus.declared == set(row.puts), proc
        assert bus.puts <= bus.declared, proc
        assert bus.subs == {i.key for i in row.subs}, proc
        assert bus.tokens == {row.token}, proc
        assert bus.watches == {i.key for i in row.watch}, proc
        # the data streams and the report are put in every run (a process's own ctl key only on an abort)
        for key in (*row.periodic, Keys(RUN).report(proc)):
            assert key in bus.puts, (proc, key)
        if proc == "world":
            assert Keys(RUN).ctl("world") in bus.puts  # ping, start, stop


def test_the_access_control_allows_exactly_what_the_loops_do(run) -> None:
    sc, buses = run
    cfg = acl_config(sc, RUN)
    everyone = list(buses)
    for proc, bus in buses.items():
        for key in bus.puts:
            # allowed to this process, and to nobody else of the run
            assert [p for p in everyone if allowed(cfg, p, "put", "ingress", key)] == [proc], key
        for key in bus.subs:
            assert allowed(cfg, proc, "declare_subscriber", "ingress", key), (proc, key)
        for key in bus.tokens:
            assert allowed(cfg, proc, "liveliness_token", "ingress", key), (proc, key)
        for key in bus.watches:
            assert allowed(cfg, proc, "declare_liveliness_subscriber", "ingress", key), (proc, key)
    # and nothing more: every key a process may put is one it declared
    grants: dict[str, set[str]] = defaultdict(set)
    for r in cfg["rules"]:
        if r["id"].endswith("/out"):
            grants[r["id"][:-4]] |= set(r["key_exprs"])
    for proc, bus in buses.items():
        assert grants[proc] == bus.declared, proc
