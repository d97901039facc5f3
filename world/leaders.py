"""``corral world --leaders``: the virtual leaders as their own process.

Leaders are open-loop paths (the scenario's expressions), so one small process
publishes the state of every leader it hosts: by default the launcher starts one
``leaders`` process for all of them (fewer processes to schedule on small
machines); ``--leaders-each`` starts one ``leader-<id>`` process per leader.

Per tick k it publishes ``StateMsg(seq=k, q, dq, v = dq)`` on
``corral/<run>/leader/<id>/state`` -- in lockstep when the world's tick k
arrives, in realtime at ``t0 + k P`` by its own wall clock.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from corral.metrics import percentiles
from corral.node import Node, Stop
from corral.node_conf import NodeConf
from wire.messages import CtlMsg, ReportMsg, StateMsg, TickMsg
from wire.scenario import Scenario
from world.core import PathSet

__all__ = ["LeaderLoop", "run_leaders", "leaders_proc"]

log = logging.getLogger("world.leaders")


def leaders_proc(ids: list[int], all_ids: list[int]) -> str:
    """Process name: ``leaders`` when it hosts them all, else ``leader-<id>``."""
    return "leaders" if sorted(ids) == sorted(all_ids) else "leader-" + "-".join(str(i) for i in ids)


class LeaderLoop:
    """Publishes the hosted leaders' states, tick by tick."""

    def __init__(self, node: Node, sc: Scenario, ids: list[int], conf: NodeConf) -> None:
        self.node, self.sc, self.ids, self.conf = node, sc, ids, conf
        by_id = {ld.id: ld for ld in sc.leader}
        self.dt = sc.run.control_period_s
        self.paths = PathSet([by_id[i].position for i in ids], sc.dof, self.dt)
        self.n = int(round(sc.run.duration_s / self.dt))
        self.keys = [node.keys.leader_state(i) for i in ids]
        self.out_degree = {i: sum(1 for dc in sc.delay_class for src, _ in dc.edges if src == i) for i in ids}
        self.seq = -1
        self.deadline_misses = 0
        self.jitter_ns: list[int] = []
        inb = node.inbound
        inb.subscribe(node.keys.ctl("world"), "ctl")
        inb.subscribe(node.keys.ctl("launcher"), "ctl")
        if conf.clock == "lockstep":
            inb.subscribe(node.keys.tick, "tick")
        inb.liveliness(node.keys.alive("world"), "alive")
        for key in self.keys + [node.keys.ctl(node.proc)]:
            node.declare(key)

    def handle(self, tag: str, key: str, data: bytes) -> None:
        codec = self.node.codec
        if tag == "tick":
            tick = codec.decode(data, (TickMsg, CtlMsg), key)  # the world also pings on the tick key
            if isinstance(tick, TickMsg):
                self.seq = max(self.seq, tick.hdr.seq)
        elif tag == "ctl":
            msg = codec.decode(data, CtlMsg, key)
            if msg is not None and msg.what in ("stop", "abort"):
                raise Stop(f"{msg.what} from {msg.hdr.sender}" + (f": {msg.reason}" if msg.reason else ""), 0)
        elif tag == "alive" and data == b"-":
            # a stop/abort may still be queued behind the token's disappearance (another subscription)
            deadline = time.monotonic() + 1.0
            while (left := deadline - time.monotonic()) > 0:
                item = self.node.inbound.get(left)
                if item is not None and item[0] == "ctl":
                    self.handle(*item)  # raises Stop(0) on stop/abort
            raise Stop("the world's liveliness token is gone", 1)

    def _drain(self, timeout_s: float) -> None:
        item = self.node.inbound.get(timeout_s)
        while item is not None:
            self.handle(*item)
            item = self.node.inbound.get(0)

    def _probe(self) -> None:
        for i, key in zip(self.ids, self.keys):
            self.node.put(key, CtlMsg(self.node.hdr(-1), "probe", value=i))

    def publish(self, k: int) -> None:
        p, v, _ = self.paths.at_tick(k)
        node = self.node
        for j, (i, key) in enumerate(zip(self.ids, self.keys)):
            q, dq = p[j].tolist(), v[j].tolist()
            node.put(key, StateMsg(node.hdr(k), i, q, dq, dq))

    def run(self) -> None:
        start = self.node.wait_start(self.handle, lambda: True, self._probe, self.conf.wait_timeout_s * 3)
        if self.conf.clock == "lockstep":
            for k in range(self.n):
                t0 = time.monotonic()
                while self.seq < k:
                    # one item at a time: a stop queued right behind the last tick must not
                    # pre-empt that tick's states (a recording would lack them)
                    item = self.node.inbound.get(0.05)
                    if item is not None:
                        self.handle(*item)
                    if time.monotonic() - t0 > self.conf.wait_timeout_s:
                        raise Stop(f"leaders: no tick {k} from the world within {self.conf.wait_timeout_s:g} s", 1)
                self.publish(k)
        else:
            period = self.dt / self.conf.speed
            k = 0
            while k < self.n:
                wake = start.t0_wall + k * period
                while (left := wake - time.time()) > 0:
                    self._drain(left)
                self.jitter_ns.append(int((time.time() - wake) * 1e9))
                self.publish(k)
                done = time.time()
                k += 1
                if done > start.t0_wall + k * period:
                    self.deadline_misses += 1
                    k = max(k, int((done - start.t0_wall) / period) + 1)
        # stay until the world stops the run (agents may still need our last states)
        deadline = time.monotonic() + self.conf.wait_timeout_s
        while time.monotonic() < deadline:
            self._drain(0.1)

    def report(self, proc: str, status: str, reason: str) -> ReportMsg:
        node = self.node
        jit = percentiles(self.jitter_ns)
        sent = sum(self.out_degree.values()) * (node.published["StateMsg"] // max(len(self.ids), 1))
        counters = {"sent": sent, "published_state": node.published["StateMsg"], "deadline_misses": self.deadline_misses,
                    "rejected": node.codec.total_rejected, **node.codec.counts()}
        stats = {"jitter_p50_us": jit["p50"], "jitter_p99_us": jit["p99"], "jitter_max_us": jit["max"]}
        stats = {k: float(v) for k, v in stats.items() if np.isfinite(v)}
        return ReportMsg(node.hdr(self.seq), proc, "leaders", status, reason, counters, stats)


def run_leaders(conf: NodeConf, sc: Scenario, ids: list[int]) -> int:
    """Run the leaders ``ids``; returns the exit status."""
    proc = leaders_proc(ids, sc.leader_ids)
    node = Node(proc, conf.run_id, conf.bus, report_dir=conf.report_dir)
    loop = LeaderLoop(node, sc, ids, conf)
    node.declare_alive()
    status, reason, code = "ok", "", 0
    try:
        try:
            loop.run()
        except Stop as stop:
            if stop.code:
                status, reason, code = "failed", stop.reason, stop.code
                log.error("%s: %s", proc, stop.reason)
            else:
                log.info("%s: %s", proc, stop.reason)
        node.report(loop.report(proc, status, reason))
    finally:
        node.close()
    return code
