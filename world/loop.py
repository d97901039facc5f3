"""The world's tick loop: publish the measurements, collect the commands, advance the plants.

Per tick k the world publishes ``TickMsg`` (every follower's measured q, dq and
the obstacles' p, v, a at t = k dt), collects the followers' ``CmdMsg`` for k,
closes the tick with :class:`world.tick.TickCore` (targets, errors, metrics, recording:
the same code as the in-process run) and integrates the plants over [t, t + dt] with the
torques held (:meth:`world.core.World.advance` on the same stacked float64 array as the
in-process run, so the lockstep digest and ``timeseries.npz`` agree bit for bit).

``lockstep``: it waits for every command of tick k (bounded) before advancing.
``realtime``: it wakes at ``t0 + k P`` (P = dt / speed), integrates the last
period with the latest command of each follower (zero-order hold; a follower
that missed the period is counted as a stale command), then publishes tick k.

Before tick 0 the world pings until every expected process (``--expect``) has a
liveliness token and answered ``ready`` (followers answer only once they have
heard every in-neighbour), and every ``--expect-alive`` process (the bus recorder)
has a liveliness token, then publishes ``start`` with the shared start time.

Who is alive and ready, and the safe behaviour of a lost or silent follower (the
brake, the realtime command watchdog, the lockstep abort) are
:mod:`world.supervision`; the process around the loop is :mod:`world.node`.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from plant.barriers import safety_terms
from runtime.clock import TickClock, collect_in_slack
from runtime.conf import RunOptions
from runtime.dataflow import world_flow
from runtime.histogram import TimingSamples
from runtime.loop import NodeLoop
from runtime.metrics import percentiles
from runtime.node import Node, Stop
from wire.derived import n_ticks
from wire.jsonsafe import json_safe
from wire.keys import agent_proc
from wire.messages import CmdMsg, CtlMsg, ReportMsg, TickMsg
from wire.scenario import Scenario
from world.core import World
from world.hold import HoldGuard
from world.supervision import Supervision
from world.tick import RECORD_EVERY, TickCore, true_s

__all__ = ["WorldLoop"]

# the world process's logger (its log lines keep the name they always had)
log = logging.getLogger("world.node")

#: a command whose t_send is further than this from the world's clock comes from a skewed clock (counted)
CLOCK_SKEW_S = 0.25


class WorldLoop(NodeLoop):
    """The world process's state and loops.

    Parameters
    ----------
    node : Node
        The world's bus node.
    sc : Scenario
        The run's scenario.
    conf : RunOptions
        Clock, speed, waits.
    expect, expect_alive : list of str
        Processes tick 0 waits for (alive and ready; only alive).
    out : Path, optional
        Where ``timeseries.npz`` goes.
    on_frame : callable, optional
        The run's live sink (Rerun/MCAP), fed every recorded tick.
    record_every : int
        Ticks between recorded frames (the in-process run's default).
    """

    def __init__(self, node: Node, sc: Scenario, conf: RunOptions, expect: list[str], out: Path | None,
                 on_frame: Callable[[dict], None] | None = None, expect_alive: list[str] = (),
                 record_every: int = RECORD_EVERY) -> None:
        super().__init__(node)
        self.sc, self.conf, self.out = sc, conf, out
        self.world = World(sc)
        self.dt = sc.run.control_period_s
        self.n = n_ticks(sc)
        self.ids = sc.follower_ids
        self.index = {fid: i for i, fid in enumerate(self.ids)}
        # a run can last hours (corral soak): the frames go to disk as they come, so memory stays bounded
        self.core = TickCore(sc, record_every, on_frame, spool_dir=out / ".frames" if out is not None else None)
        self.names = self.core.names
        self.geom = self.core.geom
        self.metrics = self.core.metrics
        # the estimates the followers report with their commands; before the first one, the nominal model
        self.theta_hat = np.tile(np.asarray(sc.model.nominal_params, dtype=float), (len(self.ids), 1))
        self.sup = Supervision(node, sc, expect, expect_alive)
        self.sup.wall_tick = self.schedule_tick
        # a stale command near a barrier: brake at the first missed period, not after the watchdog's bound
        self.hold = HoldGuard(sc, self.geom, self.sup.brake_law)
        self.hold_brakes = 0
        self.cmds: dict[int, CmdMsg] = {}
        self.taus_held: np.ndarray | None = None  # what drove each plant over the last period (the next tick says)
        self.m, self.d = len(self.ids), sc.dof
        self.tau_held = np.zeros((self.m, self.d))
        self.stale_cmds = 0
        self.deadline_misses = 0
        self.slip_max_s = 0.0  # the longest the realtime clock slipped at once (a missed deadline; TickClock.slip)
        self.jitter_ns = TimingSamples()  # bounded: exact, then a histogram, over a long soak
        self.tick_ns = TimingSamples()
        self.loop_t0 = 0.0
        self.incarnation: dict[int, int] = {}  # newest incarnation of each follower's controller
        # per simulated second: stale commands, brake ticks, the world's own deadline misses (corral soak)
        self.per_s: dict[str, Counter[int]] = {"stale": Counter(), "brake": Counter(), "world_miss": Counter(),
                                               "clock_skew": Counter()}
        #: the world's row of the run's dataflow (the router's ACL is made from it)
        self.flow = world_flow(node.keys)
        # real time: the commands are read at the deadline, a quiet subscription (no wake-up for each of
        # them); lockstep: the world waits for them, each wakes it
        how = {"cmd": {"wake": conf.clock == "lockstep"}}
        for inp in self.flow.subs:
            node.inbound.subscribe(inp.key, inp.tag, **how.get(inp.tag, {}))
        for inp in self.flow.watch:
            node.inbound.liveliness(inp.key, inp.tag)
        for key in self.flow.puts:  # a paused subscriber must not hold the clock: the tick is dropped then
            node.declare(key, drop=conf.clock == "realtime" and key in self.flow.periodic)

    # -- inbound -----------------------------------------------------------------------
    def handle(self, tag: str, key: str, data: bytes) -> None:
        codec = self.node.codec
        if tag == "cmd":
            cmd = codec.decode(data, (CmdMsg, CtlMsg), key)
            # security: the router lets only agent-<id> put on agent/<id>/cmd; the payload only the world can
            # check -- header sender (and agent id) must be that key's owner, else a forged or misrouted command
            owner = key.rsplit("/", 2)[-2]
            if cmd is not None and (cmd.hdr.sender != f"agent-{owner}"
                                    or isinstance(cmd, CmdMsg) and str(cmd.agent_id) != owner):
                codec.reject("sender", key)
                return
            if isinstance(cmd, CtlMsg):
                if cmd.what == "ready":
                    self.sup.on_ready(cmd.hdr.sender)
                return
            if cmd is None:
                return
            if cmd.agent_id not in self.index or len(cmd.tau) != self.d or len(cmd.s) != len(self.names):
                codec.reject("shape", key)
                return
            if abs(cmd.hdr.t_send - time.time()) > CLOCK_SKEW_S:  # a follower's clock is off (one host: sub-ms)
                self.per_s["clock_skew"][int(self.k * self.dt)] += 1
            inc, known = cmd.hdr.incarnation, self.incarnation.get(cmd.agent_id)
            if known is not None and inc < known:  # a stale process: its controller has been replaced
                codec.reject("incarnation", key)
                return
            if known is not None and inc > known:  # a restarted controller: its numbering starts over
                self.cmds.pop(cmd.agent_id, None)
            self.incarnation[cmd.agent_id] = inc
            if cmd.agent_id in self.sup.dead and cmd.hdr.seq >= self.k - 1:
                self.sup.on_rejoin(cmd.agent_id, self.k, known is not None and inc > known)
            cur = self.cmds.get(cmd.agent_id)
            if cur is None or cmd.hdr.seq > cur.hdr.seq:
                self.cmds[cmd.agent_id] = cmd
        elif tag == "ctl":
            msg = codec.decode(data, CtlMsg, key)
            if msg is not None and msg.hdr.sender != key.rsplit("/", 1)[-1]:  # ctl/<proc> is proc's alone
                codec.reject("sender", key)
                return
            if msg is None or msg.hdr.sender == "world":
                return
            if msg.what == "ready":
                self.sup.on_ready(msg.hdr.sender)
            elif msg.what == "abort":  # the world is the one that says stop; an abort from anyone ends the run
                self.handle_ctl(key, data)
        elif tag == "alive":
            self.sup.on_liveliness(key, data, self.k)

    # -- start -------------------------------------------------------------------------
    def handshake(self) -> float:
        """Ping until every expected process is alive and ready; returns the start time."""
        timeout = self.conf.wait_timeout_s * 3
        t0 = time.monotonic()
        next_ping = 0.0

        def ping() -> float:
            nonlocal next_ping
            now = time.monotonic()
            if now >= next_ping:  # on the tick key too: followers answer once that path works
                self.node.ctl("ping")
                self.node.put(self.node.keys.tick, CtlMsg(self.node.hdr(-1), "ping"))
                next_ping = now + 0.02
            return max(next_ping - now, 0.001)

        self.wait_for(self.sup.all_ready, timeout,
                      lambda: f"world: not ready within {timeout:g} s: {', '.join(self.sup.missing())}", between=ping)
        lead_s = 0.0 if self.conf.clock == "lockstep" else 0.2
        t_start = time.time() + lead_s
        self.mark_loop_start()
        self.node.ctl("start", t0_wall=t_start, value=self.n)
        log.info("start: %d ticks, %s clock, %d processes ready after %.2f s", self.n, self.conf.clock,
                 len(self.sup.ready), time.monotonic() - t0)
        return t_start

    # -- one tick ------------------------------------------------------------------------
    def publish_tick(self, k: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        w, t = self.world, k * self.dt
        lp = w.leaders.at_tick(k)[0].copy()
        ob = tuple(a.copy() for a in w.obstacles.at_tick(k))
        # over [t_{k-1}, t_k]; none if not finite (the world braked a plant it could not integrate: every
        # follower would reject a tick carrying it)
        held = [] if self.taus_held is None or not np.isfinite(self.taus_held).all() else self.taus_held.tolist()
        self.node.put(self.node.keys.tick, TickMsg(self.node.hdr(k), t, w.q.tolist(), w.dq.tolist(), ob[0].tolist(),
                                                   ob[1].tolist(), ob[2].tolist(), held,
                                                   self.wall_clock.slip_s if self.wall_clock is not None else 0.0))
        return lp, ob

    def close_tick(self, k: int, lp: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray], exact: bool) -> None:
        """Tick k with the commands held: the safe behaviour where it must, the tick core, then the plants."""
        w = self.world
        taus = np.zeros((self.m, self.d))
        # lockstep: the controllers' own s (same inputs, same bits as the in-process run); realtime: the truth
        s_all = np.zeros((self.m, len(self.names))) if exact else true_s(w.q, ob[0], self.geom)
        modes = []
        for i, fid in enumerate(self.ids):
            cmd = self.cmds.get(fid)
            why = self.sup.override(fid, cmd, k, exact)
            if why is not None:  # lost, or silent too long: the safe behaviour drives the plant
                self.per_s["brake"][int(k * self.dt)] += 1
                taus[i] = self.sup.brake(w.q[i], w.dq[i], ob)
                modes.append("brake")
                if exact:  # no controller s for this follower: compute it from the true state
                    s_all[i] = safety_terms(w.q[i], w.dq[i], *ob, self.geom)[0]
                if why == "watchdog":
                    self.stale_cmds += 1
                continue
            assert cmd is not None  # override() brakes a follower without any command
            if not exact and cmd.hdr.seq != k and not self.hold.may_hold(w.q[i], w.dq[i], ob, np.asarray(cmd.tau)):
                # stale, and a barrier within reach of the held torque: the brake, from this period on
                self.hold_brakes += 1
                self.stale_cmds += 1
                self.per_s["brake"][int(k * self.dt)] += 1
                self.per_s["stale"][int(k * self.dt)] += 1
                taus[i] = self.sup.brake(w.q[i], w.dq[i], ob)
                modes.append("brake")
                continue
            if cmd.hdr.seq != k:
                self.stale_cmds += 1
                self.per_s["stale"][int(k * self.dt)] += 1
            taus[i] = cmd.tau
            modes.append(cmd.mode)
            if len(cmd.theta_hat) == self.theta_hat.shape[1]:
                self.theta_hat[i] = cmd.theta_hat
            if exact:
                s_all[i] = cmd.s
            if cmd.hdr.seq == k:
                self.core.timing(cmd.step_ns, cmd.qp_ns, cmd.stale)
        self.core.close(k, w.q, w.dq, lp, ob[0], s_all, modes, taus, self.theta_hat)
        w.advance(taus)
        self.core.substeps(w.substep_t, w.substep_s)
        self.taus_held = taus

    def progress(self, k: int) -> None:
        if k % 100 == 0 or k == self.n:
            self.node.ctl("progress", value=self.n, seq=k)

    # -- clocks ----------------------------------------------------------------------------
    def waiting(self, k: int) -> list[int]:
        """The followers whose command of tick ``k`` the lockstep world still waits for."""
        cmds = self.cmds
        return [fid for fid in self.ids if (fid not in cmds or cmds[fid].hdr.seq < k) and self.sup.waiting_for(fid)]

    def run_lockstep(self) -> None:
        timeout = self.conf.wait_timeout_s
        self.loop_t0 = time.perf_counter()
        last = time.perf_counter_ns()
        for k in range(self.n):
            self.k = k
            now_ns = time.perf_counter_ns()
            if k:
                self.tick_ns.append(now_ns - last)
            last = now_ns
            lp, ob = self.publish_tick(k)
            self.wait_for(lambda: not self.waiting(k), timeout, lambda: f"world: tick {k}: no command from "
                          f"{', '.join(agent_proc(f) for f in self.waiting(k))} within {timeout:g} s")
            self.close_tick(k, lp, ob, exact=True)
            self.progress(k + 1)
            self.sup.check_lockstep(k)  # a lost follower: abort once its plant has been braked

    def run_realtime(self, t_start: float) -> None:
        """Tick k is due at ``t0 + k P`` (absolute, monotonic); the garbage collector runs in the slack."""
        clock = self.wall_clock = TickClock(t_start, self.dt / self.conf.speed)
        period = clock.period_s
        self.loop_t0 = time.perf_counter()
        lp, ob = None, None
        self.enter_realtime(min(self.conf.rt_priority + 1, 99) if self.conf.rt_priority else 0)  # the clock: above the followers
        try:
            for k in range(self.n + 1):
                self.k = k
                self.serve_until(clock.deadline(k))
                self.drain(0)
                late = clock.late_s(k)
                self.jitter_ns.append(int(late * 1e9))
                if late > period:  # missed: slip (the simulator pauses) rather than replay the missed periods
                    self.deadline_misses += 1
                    self.per_s["world_miss"][int(k * self.dt)] += 1
                    clock.slip(late)
                    self.slip_max_s = max(self.slip_max_s, late)
                if lp is not None and ob is not None:
                    self.close_tick(k - 1, lp, ob, exact=False)
                    self.progress(k)
                if k < self.n:
                    lp, ob = self.publish_tick(k)
                    collect_in_slack(clock.deadline(k + 1))
        finally:
            self.leave_realtime()

    # -- the end -------------------------------------------------------------------------
    def linger(self, timeout_s: float = 10.0) -> None:
        """After ``stop``: stay until the others have left (bounded), so that nobody sees the
        world's token vanish before the stop."""
        self.sup.finished = True
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.sup.others_alive():
            try:
                self.drain(0.05)
            except Stop:
                pass

    def report(self, status: str, reason: str) -> ReportMsg:
        node = self.node
        summary = self.metrics.summary()
        summary["safe_behaviour"] = self.sup.summary()
        summary["events"] = self.sup.events
        summary["ticks_done"] = self.metrics.ticks
        summary["plant_faults"] = self.world.fault_summary(self.ids)
        summary["supervision"] = {"timeline": self.sup.timeline,
                                  "rejected_at": sorted([k, n] for k, n in self.rejected_at.items()),
                                  **{f"{name}_per_s": sorted([sec, n] for sec, n in c.items())
                                     for name, c in self.per_s.items()}}
        jit = percentiles(self.jitter_ns)
        counters = {"published_tick": node.published["TickMsg"], "stale_cmds": self.stale_cmds,
                    "deadline_misses": self.deadline_misses, "brake_ticks": self.sup.brake_ticks,
                    "watchdog_ticks": self.sup.watchdog_ticks, "hold_brakes": self.hold_brakes, "ring_full": node.inbound.ring_full,
                    "rejected": node.codec.total_rejected, **node.codec.counts()}
        tick = percentiles(self.tick_ns)
        stats = {"jitter_p50_us": jit["p50"], "jitter_p99_us": jit["p99"], "jitter_max_us": jit["max"],
                 "tick_min_us": tick["min"], "tick_p50_us": tick["p50"], "tick_p99_us": tick["p99"],
                 "loop_wall_s": time.perf_counter() - self.loop_t0 if self.loop_t0 else 0.0,
                 "slip_s": self.wall_clock.slip_s if self.wall_clock is not None else 0.0, "slip_max_s": self.slip_max_s,
                 **self.process_stats()}
        return ReportMsg(node.hdr(self.k), "world", "world", status, reason, counters,
                         {k: float(v) for k, v in stats.items() if np.isfinite(v)}, [], self.world.q.tolist(),
                         self.world.dq.tolist(), [], json_safe(summary))

    def write_series(self) -> None:
        series = self.core.series()
        if self.out is None or not series:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(self.out / "timeseries.npz", **series)
        self.core.frames.remove()
