"""The follower's fixed-rate loop around :class:`agent.law.controller.FollowerController`.

Per tick k (the same four phases as :mod:`corral.inproc`):

1. take the world's measurement of tick k (own q, dq; obstacles p, v, a);
2. publish the state message (q, dq, v_hat) with seq k;
3. take the in-neighbour messages the netem delay line releases at k;
4. step the controller and publish the torque command for k.

Clocks
------
``lockstep``: each phase waits (bounded by ``wait_timeout_s``, failing loudly
with the names of the missing inputs) for its inputs: the tick-k measurement,
then every in-neighbour's messages sent before k (all that can be due by k).
Because the delay line releases exactly the messages due by k, the controller
sees the same inputs as in the in-process run and the digests agree bit for bit.

``realtime``: the world publishes tick k at ``t0 + k P`` (``P = dt / speed`` wall
seconds) by its wall clock; the agent steps as soon as the measurement arrives and
uses whatever neighbour messages the delay line has released by then -- nothing
waits.  A command published after ``t0 + (k + 1) P`` (when the world integrates
tick k) is a deadline miss; a loop that falls behind takes the newest measurement
and skips the ticks in between (each skipped tick is a miss; the controller's
own-state history is held over the gap so neighbour samples are paired with the
nearest own sample; its observer (6), adaptive law (12) and the filter's observer
(53) integrate over the time that passed, and neighbour samples stamped after the
tick it steps wait for that tick: ``FollowerController._period`` / ``_receive``,
``ObCbfFilter._catch_up``).  The loop jitter is the delay from ``t0 + k P`` to the step.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np

from agent.law.make import make_controller
from agent.process.inbox import NeighbourInbox
from agent.setup import follower_specs
from agent.spec import FollowerSpec, ObstacleState
from netem.faults import FaultPlan, load_plan
from netem.topology import build_links
from runtime.clock import TickClock, collect_in_slack
from runtime.conf import RunOptions
from runtime.dataflow import follower_flow
from runtime.histogram import TimingSamples
from runtime.loop import NodeLoop
from runtime.metrics import percentiles
from runtime.node import Node, Stop
from wire.derived import n_ticks
from wire.keys import agent_proc
from wire.messages import CmdMsg, CtlMsg, ReportMsg, StateMsg, TickMsg
from wire.paths import PathSet
from wire.scenario import Scenario

__all__ = ["AgentLoop", "proc_ids"]

log = logging.getLogger("agent.process.loop")

#: a realtime follower writes what it has detected this often (simulated seconds): see AgentLoop.checkpoint
CHECKPOINT_S = 5.0


def proc_ids(proc: str, leader_ids: list[int]) -> list[int]:
    """Agent ids a process name stands for (``agent-3`` -> [3], ``leaders`` -> all leaders)."""
    if proc.startswith("agent-"):
        return [int(proc[6:])]
    if proc.startswith("leader-"):
        return [int(proc[7:])]
    if proc == "leaders":
        return list(leader_ids)
    return []


@dataclass
class _Counts:
    deadline_misses: int = 0
    skipped: int = 0
    stale: int = 0
    stale_meas: int = 0
    waits_s: float = 0.0
    # bounded timing samples (exact, then a histogram): constant memory over a long soak
    step_ns: TimingSamples = field(default_factory=TimingSamples)
    jitter_ns: TimingSamples = field(default_factory=TimingSamples)


def _sent_by_owner(msg: StateMsg | CtlMsg, key: str, state_keys: dict[int, str], leaders: frozenset[int]) -> bool:
    """Whether a state (or probe) on ``key`` comes from the process that owns the key: agent-<id> for a
    follower's, the leaders process (``leaders`` or ``leader-<ids>``) for a leader's (docs/security.md)."""
    aid = msg.agent_id if isinstance(msg, StateMsg) else msg.value
    if state_keys.get(aid) != key:
        return isinstance(msg, StateMsg)  # a state on a foreign key: the existing "kind" check counts it
    sender = msg.hdr.sender
    if aid in leaders:
        return sender == "leaders" or (sender.startswith("leader-") and str(aid) in sender.split("-")[1:])
    return sender == agent_proc(aid)


def _warm_up(spec: FollowerSpec, sc: Scenario) -> None:
    """A few throwaway steps of a second controller: imports, solver set-up and caches
    are paid before the start, not in the first realtime periods."""
    ctrl = make_controller(spec)
    fo = next(f for f in sc.follower if f.id == spec.agent_id)
    ob = PathSet([o.position for o in sc.obstacle], sc.dof, sc.run.control_period_s).at_tick(0)
    q = np.array(fo.q0, dtype=float)
    for k in range(3):
        ctrl.step(k, q, np.zeros_like(q), [], ObstacleState(*(a.copy() for a in ob)))


class AgentLoop(NodeLoop):
    """One follower on the bus.

    Parameters
    ----------
    node : Node
        The process's bus node (bus, keys, codec).
    sc : Scenario
        The scenario (overrides applied).
    agent_id : int
        This follower's id.
    conf : RunOptions
        Clock, waits and the netem impairments on top of the delay classes.
    rejoin_t0 : float, optional
        Realtime: join a run already going, started at this wall time (a restart after a crash:
        no handshake, the controller starts from the first measurement, :meth:`FollowerController.rejoin`).
    """

    def __init__(self, node: Node, sc: Scenario, agent_id: int, conf: RunOptions,
                 rejoin_t0: float | None = None) -> None:
        super().__init__(node)
        self.rejoin_t0 = rejoin_t0
        self.first_tick = -1  # the first tick this process stepped (not 0 after a restart)
        self.sc, self.id, self.conf = sc, agent_id, conf
        self.index = sc.follower_ids.index(agent_id)
        spec = follower_specs(sc, only=self.index)[0]
        self.ctrl = make_controller(spec)
        _warm_up(spec, sc)
        self.dt = sc.run.control_period_s
        #: ticks between checkpoints of what this incarnation detected (5 simulated seconds), each follower
        #: at its own offset in that interval: ten followers writing their files in the same tick delayed
        #: the last slots of the period by up to 30 ms (docs/transport.md)
        self._checkpoint_every = max(1, round(CHECKPOINT_S / self.dt))
        self._checkpoint_offset = self.index * self._checkpoint_every // len(sc.follower_ids)
        self._checkpointed: tuple[dict, list] | None = None  # what the last checkpoint wrote
        self.n = n_ticks(sc)
        self.dof = sc.dof
        links = build_links(sc, conf.impairments())
        self.out_degree = sum(1 for _, ln in links if ln.src == agent_id)
        self.plan = load_plan(conf.netem_faults, frozenset(sc.follower_ids)) if conf.netem_faults else FaultPlan()
        self.inbox = NeighbourInbox([ln for _, ln in links if ln.dst == agent_id], self.dt, self.dof, node.codec,
                                    conf.speed, wall_clock=conf.clock == "realtime", plan=self.plan)
        self.leaders = frozenset(sc.leader_ids)
        self.heard: set[int] = set()
        self.tick: TickMsg | None = None
        self.c = _Counts()
        self.hosted = 1  # followers in this process (--agents-per-process): the process figures are shared
        #: this follower's row of the run's dataflow: what it puts and subscribes to (the router's ACL is made from it)
        self.flow = follower_flow(node.keys, agent_id, sorted(self.inbox.neighbours), self.leaders)
        self.state_key = node.keys.agent_state(agent_id)
        self.cmd_key = node.keys.agent_cmd(agent_id)
        self.tick_path = False  # the world's ping arrived on the tick key
        self.state_keys = {nid: node.keys.state_of(nid, self.leaders) for nid in self.inbox.neighbours}
        for key in self.flow.puts:  # periodic streams: dropped, not blocked, when congested in real time
            node.declare(key, drop=conf.clock == "realtime" and key in self.flow.periodic)
        self._subscribe()

    # -- bus ---------------------------------------------------------------------------
    def _subscribe(self) -> None:
        inb = self.node.inbound
        # in its own slot of the period a follower reads the measurement that is already there: a quiet
        # subscription (no wake-up when it arrives); stepping on arrival needs the wake-up.  The neighbours'
        # states are normally there before they are needed: no wake-up each; in lockstep a follower waits for
        # them on every tick, so they are held by a callback that wakes it at once when it does (not polled)
        spread = self.conf.clock == "realtime" and self.conf.agent_phase == "spread"
        how = {"tick": {"wake": not spread}, "state": {"wake": False, "polled": self.conf.clock != "lockstep"}}
        for inp in self.flow.subs:
            inb.subscribe(inp.key, inp.tag, **how.get(inp.tag, {}))
        for inp in self.flow.watch:
            inb.liveliness(inp.key, inp.tag)

    def handle(self, tag: str, key: str, data: bytes) -> None:
        """Dispatch one inbound sample (decoding happens here, on the loop thread)."""
        codec = self.node.codec
        if tag == "state":
            msg = codec.decode(data, (StateMsg, CtlMsg), key)
            if msg is not None and not _sent_by_owner(msg, key, self.state_keys, self.leaders):
                codec.reject("sender", key)  # the payload, which the router's access control cannot check
                return
            if isinstance(msg, StateMsg):
                if key != self.state_keys.get(msg.agent_id):  # a state must come on its sender's own key
                    codec.reject("kind", key)
                else:
                    self.inbox.take(msg, key, time.time())
            elif isinstance(msg, CtlMsg) and msg.what == "probe":
                self.heard.add(msg.value)
        elif tag == "tick":
            tick = codec.decode(data, (TickMsg, CtlMsg), key)
            if tick is not None and tick.hdr.sender != "world":
                codec.reject("sender", key)
                return
            if isinstance(tick, CtlMsg):
                self.tick_path = self.tick_path or tick.what == "ping"
            elif tick is not None and len(tick.q) == len(self.sc.follower) and (self.tick is None or tick.hdr.seq > self.tick.hdr.seq):
                if len(tick.q[self.index]) != self.dof or len(tick.dq[self.index]) != self.dof:
                    codec.reject("shape", key)
                else:
                    self.tick = tick
                    if self.wall_clock is not None:  # the world's clock slipped: so do this loop's slots
                        self.wall_clock.follow(tick.slip_s)
        elif tag == "ctl":
            self.handle_ctl(key, data)
        elif tag == "alive" and data == b"+":  # an in-neighbour (back) on the bus: wait for it again
            self.inbox.dead -= set(proc_ids(key.rsplit("/", 1)[-1], self.sc.leader_ids))
        elif tag == "alive" and data == b"-":
            if self.is_world_gone(tag, key, data):
                self.world_gone()
            lost = set(proc_ids(key.rsplit("/", 1)[-1], self.sc.leader_ids)) & self.inbox.neighbours
            if lost:
                log.warning("in-neighbour(s) %s lost (liveliness); no longer waiting for them", sorted(lost))
                self.inbox.dead |= lost

    def _probe(self) -> None:
        self.node.put(self.state_key, CtlMsg(self.node.hdr(-1), "probe", value=self.id))

    def _ready(self) -> bool:
        return self.tick_path and self.inbox.neighbours <= self.heard

    def _reply_ready(self) -> None:
        """'ready' goes on the command key: it proves the path the commands take."""
        self.node.put(self.cmd_key, CtlMsg(self.node.hdr(-1), "ready"))

    # -- one control step ----------------------------------------------------------------
    def _step(self, k: int, tick: TickMsg) -> int:
        """Phases 2-4 of tick k; returns the step time in ns."""
        if self.first_tick < 0:
            self.first_tick = k
        node, ctrl, i, d = self.node, self.ctrl, self.index, self.dof
        q = np.array(tick.q[i], dtype=float)
        dq = np.array(tick.dq[i], dtype=float)
        if self.plan:
            node.clock_offset_s = self.plan.clock_offset_s(self.id, k)
        pq, pdq, pv = ctrl.published_state(q, dq)  # the state the neighbours' law reads
        node.put(self.state_key, StateMsg(node.hdr(k), self.id, pq.tolist(), pdq.tolist(), pv.tolist()))
        if self.conf.clock == "lockstep":
            self._wait_neighbours(k)
        msgs = self.inbox.pop_due(k, time.time())
        obstacles = ObstacleState(np.array(tick.ob_p, dtype=float).reshape(-1, d),
                                  np.array(tick.ob_v, dtype=float).reshape(-1, d),
                                  np.array(tick.ob_a, dtype=float).reshape(-1, d))
        if len(tick.tau_held) == len(tick.q) and len(tick.tau_held[i]) == d:
            ctrl.plant_held(np.array(tick.tau_held[i], dtype=float))
        t0 = time.perf_counter_ns()  # the pure step has no clock: the loop times it
        out = ctrl.step(k, q, dq, msgs, obstacles)
        step_ns = time.perf_counter_ns() - t0
        self.c.stale += out.stale
        node.put(self.cmd_key, CmdMsg(node.hdr(k), self.id, out.tau.tolist(), out.mode, out.s.tolist(), step_ns,
                                      out.qp_ns, out.stale, ctrl.theta_hat.tolist()))
        return step_ns

    def _wait_neighbours(self, k: int) -> None:
        self.drain(0)  # the neighbours' states that arrived quietly

        def failure() -> str:
            names = ", ".join(f"{m} (have seq {self.inbox.line.watermark[m]})" for m in self.inbox.missing(k))
            return f"agent {self.id}: tick {k}: no state from in-neighbour(s) {names} within {self.conf.wait_timeout_s:g} s"

        self.c.waits_s += self.wait_for(lambda: self.inbox.complete_through(k), self.conf.wait_timeout_s, failure,
                                        quiet=True)

    # -- clocks ------------------------------------------------------------------------------
    def run(self) -> None:
        """Handshake, then run every tick of the scenario with the configured clock."""
        if self.rejoin_t0 is not None:
            if self.conf.clock != "realtime":
                raise Stop(f"agent {self.id}: --rejoin needs the realtime clock (a lockstep run cannot take a "
                           "restarted controller: it would no longer be the in-process run)", 2)
            log.info("agent %d: rejoining the run started at %.3f", self.id, self.rejoin_t0)
            self.mark_loop_start()
            self._run_realtime(self.rejoin_t0)
            return
        start = self.node.wait_start(self.handle, self._ready, self._probe, self.conf.wait_timeout_s * 3,
                                     self._reply_ready)
        log.info("agent %d: start (%s clock, %d ticks)", self.id, self.conf.clock, self.n)
        self.mark_loop_start()
        if self.conf.clock == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime(start.t0_wall)

    def _run_lockstep(self) -> None:
        timeout = self.conf.wait_timeout_s
        for k in range(self.n):
            self.wait_for(lambda: self.tick is not None and self.tick.hdr.seq >= k, timeout,
                          lambda: f"agent {self.id}: no measurement for tick {k} from the world within {timeout:g} s")
            self.k = k
            self.c.step_ns.append(self._step(k, self.tick))

    def _run_realtime(self, t0_wall: float) -> None:
        """A fixed-rate loop; the world's tick k is published at ``t0 + k P``.

        ``agent_phase = "spread"`` (default): this follower's slot is ``t0 + k P + phi_i``, the
        followers' phases spread over the middle of the period (``phase_s``), so that they do not
        all wake on the same message and queue for the same cores; it steps with the newest
        measurement it holds (waiting, bounded by the command deadline, if tick k's is not there
        yet).  ``"tick"``: it steps as soon as each measurement arrives.  The command for k is due
        before ``t0 + (k + 1) P`` (when the world integrates tick k): later is a deadline miss.  A
        loop that falls behind takes the newest measurement and skips the ticks in between
        (counted as misses too).  Jitter: the delay from the slot (or from ``t0 + k P``) to the step.
        """
        clock = self.wall_clock = TickClock(t0_wall, self.dt / self.conf.speed)
        spread = self.conf.agent_phase == "spread"
        phase = self.phase_s(clock.period_s) if spread else 0.0
        last = -1
        timeout = self.conf.wait_timeout_s
        self.enter_realtime(self.conf.rt_priority)
        try:
            while last < self.n - 1:
                k_next = last + 1
                if spread:  # sleep to this follower's slot of the next tick (or of the current one, if behind)
                    k_next = max(last + 1, clock.tick_now())
                    self.serve_until(clock.deadline(k_next) + phase)
                self.drain(0)  # everything that came while this follower slept, the measurement among it

                def measured(last: int = last, k_next: int = k_next) -> bool:
                    tick = self.tick
                    if tick is None or tick.hdr.seq <= last:
                        return False
                    # tick k_next's measurement is late: step with the newest one held
                    return not spread or tick.hdr.seq >= k_next or clock.late_s(k_next + 1) > -0.25 * clock.period_s

                # a late measurement: poll for it
                self.wait_for(measured, timeout, lambda: f"agent {self.id}: no measurement after tick {last} within "
                              f"{timeout:g} s", slice_s=0.002 if spread else 0.05, quiet=True)
                self.drain(0)  # take the newest measurement if several are queued
                tick = self.tick
                k = tick.hdr.seq
                self.c.jitter_ns.append(int((clock.late_s(k) - phase) * 1e9))
                if k > last + 1 and last >= 0:
                    self.c.skipped += k - last - 1
                    self.c.deadline_misses += k - last - 1
                    self.ctrl.hold_history(last, k)
                self.k = k
                if last < 0 and self.rejoin_t0 is not None:  # a restart: start from what is measured now
                    self.ctrl.rejoin(np.array(tick.q[self.index], dtype=float),
                                     np.array(tick.dq[self.index], dtype=float))
                self.c.step_ns.append(self._step(k, tick))
                if clock.late_s(k + 1) > 0:
                    self.c.deadline_misses += 1
                last = k
                if k % self._checkpoint_every == self._checkpoint_offset:
                    self.checkpoint()
                collect_in_slack(clock.deadline(k + 1) + phase)
        finally:
            self.leave_realtime()

    def checkpoint(self) -> bool:
        """What this incarnation has detected so far, to ``report_dir/<proc>.<incarnation>.detect.json``;
        True if the file was written.

        A SIGKILLed process never sends its report: without this, every fault only a killed
        follower saw (corral soak's kill comes after the others) would count as undetected.  The
        file is written again only when what it says changed (a file write costs a realtime loop
        several milliseconds); ``tick`` is the tick of the last write."""
        rd = self.node.report_dir
        if not rd:
            return False
        detections = self.inbox.line.detect.buckets()
        rejected = sorted([k, n] for k, n in self.rejected_at.items())
        if self._checkpointed == (detections, rejected):
            return False
        path = os.path.join(rd, f"{agent_proc(self.id)}.{self.node.incarnation}.detect.json")
        body = {"proc": agent_proc(self.id), "incarnation": self.node.incarnation, "tick": self.k,
                "detections": detections, "rejected_at": rejected}
        try:
            os.makedirs(rd, exist_ok=True)
            with open(path + ".tmp", "w") as fh:
                json.dump(body, fh)
            os.replace(path + ".tmp", path)
        except OSError as exc:  # a full disk must not stop a controller
            log.warning("agent %d: checkpoint not written: %s", self.id, exc)
            return False
        self._checkpointed = (detections, rejected)
        return True

    def phase_s(self, period_s: float) -> float:
        """This follower's slot after the world's tick: the followers spread over [0.2, 0.7] P."""
        m = len(self.sc.follower)
        return period_s * (0.2 + 0.5 * (self.index / (m - 1) if m > 1 else 0.0))

    # -- the end ---------------------------------------------------------------------------
    def report(self, status: str, reason: str = "") -> ReportMsg:
        c, line, node = self.c, self.inbox.line, self.node
        jit = percentiles(c.jitter_ns)
        step = percentiles(c.step_ns)
        counters = {
            "sent": node.published["StateMsg"] * self.out_degree,
            "published_state": node.published["StateMsg"],
            "published_cmd": node.published["CmdMsg"],
            "rejected": node.codec.total_rejected,
            "deadline_misses": c.deadline_misses,
            "skipped": c.skipped,
            "stale": c.stale,
            "stale_meas": c.stale_meas,
            "ticks": len(c.step_ns),
            "ring_full": node.inbound.ring_full,
            **line.counters(),
            **node.codec.counts(),
            "rejoined_neighbours": self.inbox.rejoined,
        }
        stats = {"jitter_p50_us": jit["p50"], "jitter_p99_us": jit["p99"], "jitter_max_us": jit["max"],
                 "step_p50_us": step["p50"], "step_p99_us": step["p99"], "wait_s": c.waits_s,
                 "agents_in_process": float(self.hosted), **line.stats.as_dict()}
        stats = {k: float(v) for k, v in {**stats, **self.process_stats()}.items() if np.isfinite(v)}
        body = {"detections": line.detect.buckets(), "rejected_at": sorted([k, n] for k, n in self.rejected_at.items()),
                "first_tick": self.first_tick}
        return ReportMsg(node.hdr(len(c.step_ns)), agent_proc(self.id), "agent", status, reason, counters, stats,
                         self.ctrl.state_vector().tolist(), delays=line.records[:3000], body=body)
