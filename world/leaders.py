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

import numpy as np

from runtime.bus import Bus
from runtime.clock import TickClock, collect_in_slack
from runtime.conf import NodeConf, RunOptions
from runtime.dataflow import leaders_flow
from runtime.histogram import TimingSamples
from runtime.loop import NodeLoop, outcome
from runtime.metrics import percentiles
from runtime.node import Node
from runtime.process import node_bus
from runtime.settings import Settings
from wire.derived import n_ticks
from wire.messages import CtlMsg, ReportMsg, StateMsg, TickMsg
from wire.paths import PathSet
from wire.scenario import Scenario

__all__ = ["LeaderLoop", "run_leaders", "leaders_proc"]

log = logging.getLogger("world.leaders")


def leaders_proc(ids: list[int], all_ids: list[int]) -> str:
    """Process name: ``leaders`` when it hosts them all, else ``leader-<id>``."""
    return "leaders" if sorted(ids) == sorted(all_ids) else "leader-" + "-".join(str(i) for i in ids)


class LeaderLoop(NodeLoop):
    """Publishes the hosted leaders' states, tick by tick."""

    def __init__(self, node: Node, sc: Scenario, ids: list[int], conf: RunOptions) -> None:
        super().__init__(node)
        self.sc, self.ids, self.conf = sc, ids, conf
        by_id = {ld.id: ld for ld in sc.leader}
        self.dt = sc.run.control_period_s
        self.paths = PathSet([by_id[i].position for i in ids], sc.dof, self.dt)
        self.n = n_ticks(sc)
        self.keys = [node.keys.leader_state(i) for i in ids]
        self.out_degree = {i: sum(1 for dc in sc.delay_class for src, _ in dc.edges if src == i) for i in ids}
        self.seq = -1
        self.deadline_misses = 0
        self.jitter_ns = TimingSamples()  # bounded over a long soak
        #: this process's row of the run's dataflow (the router's ACL is made from it)
        self.flow = leaders_flow(node.keys, ids, node.proc)
        # lockstep: each tick is the clock, it wakes the loop; realtime: only its slip is read (the world's
        # clock slipped, so do the leaders'), a quiet subscription polled when the loop serves its inputs
        how = {"tick": {"wake": conf.clock == "lockstep"}}
        for inp in self.flow.subs:
            node.inbound.subscribe(inp.key, inp.tag, **how.get(inp.tag, {}))
        for inp in self.flow.watch:
            node.inbound.liveliness(inp.key, inp.tag)
        for key in self.flow.puts:  # periodic streams: dropped, not blocked, when congested in real time
            node.declare(key, drop=conf.clock == "realtime" and key in self.flow.periodic)

    def handle(self, tag: str, key: str, data: bytes) -> None:
        codec = self.node.codec
        if tag == "tick":
            tick = codec.decode(data, (TickMsg, CtlMsg), key)  # the world also pings on the tick key
            if isinstance(tick, TickMsg) and tick.hdr.sender == "world":
                self.seq = max(self.seq, tick.hdr.seq)
                if self.wall_clock is not None:  # the world's clock slipped: the leaders' ticks move with it
                    self.wall_clock.follow(tick.slip_s)
        elif tag == "ctl":
            self.handle_ctl(key, data)
        elif self.is_world_gone(tag, key, data):
            self.world_gone()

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
        self.mark_loop_start()
        if self.conf.clock == "lockstep":
            timeout = self.conf.wait_timeout_s
            for k in range(self.n):
                # one item at a time: a stop queued right behind the last tick must not
                # pre-empt that tick's states (a recording would lack them)
                self.wait_for(lambda: self.seq >= k, timeout,
                              lambda: f"leaders: no tick {k} from the world within {timeout:g} s", one_at_a_time=True)
                self.k = k
                self.publish(k)
        else:
            clock = self.wall_clock = TickClock(start.t0_wall, self.dt / self.conf.speed)
            self.enter_realtime(self.conf.rt_priority)
            try:
                k = 0
                while k < self.n:
                    self.serve_until(clock.deadline(k))
                    self.jitter_ns.append(int(clock.late_s(k) * 1e9))
                    self.k = k
                    self.publish(k)
                    k += 1
                    if clock.late_s(k) > 0:  # published after the next tick was due: skip to the current one
                        self.deadline_misses += 1
                        k = max(k, clock.tick_now() + 1)
                    collect_in_slack(clock.deadline(k))
            finally:
                self.leave_realtime()
        # stay until the world stops the run (agents may still need our last states)
        self.linger_until_stop(self.conf.wait_timeout_s)

    def report(self, proc: str, status: str, reason: str) -> ReportMsg:
        node = self.node
        jit = percentiles(self.jitter_ns)
        sent = sum(self.out_degree.values()) * (node.published["StateMsg"] // max(len(self.ids), 1))
        counters = {"sent": sent, "published_state": node.published["StateMsg"], "deadline_misses": self.deadline_misses,
                    "rejected": node.codec.total_rejected, **node.codec.counts()}
        stats = {"jitter_p50_us": jit["p50"], "jitter_p99_us": jit["p99"], "jitter_max_us": jit["max"]}
        stats = {k: float(v) for k, v in {**stats, **self.process_stats()}.items() if np.isfinite(v)}
        return ReportMsg(node.hdr(self.seq), proc, "leaders", status, reason, counters, stats)


def run_leaders(conf: NodeConf, sc: Scenario, ids: list[int], env: Settings = Settings(),
                bus: Bus | None = None) -> int:
    """Run the leaders ``ids``; returns the exit status (``bus``: see :func:`agent.process.node.run_agent`)."""
    proc = leaders_proc(ids, sc.leader_ids)
    with node_bus(conf, env, bus) as b, Node(proc, conf.run_id, b, report_dir=conf.report_dir,
                                             quiet=env.quiet is not False) as node:
        loop = LeaderLoop(node, sc, ids, conf.options)
        node.declare_alive()
        status, reason, code = outcome(loop.run)
        if code:
            log.error("%s: %s", proc, reason)
        else:
            status = "ok"  # stopped by the world (or a signal): the leaders did their part
            log.info("%s: %s", proc, reason or "done")
        node.report(loop.report(proc, status, reason if code else ""))
    return code
