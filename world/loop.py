"""The world's tick loop: publish the measurements, collect the commands, advance the plants.

Per tick k the world publishes ``TickMsg`` (every follower's measured q, dq and
the obstacles' p, v, a at t = k dt), collects the followers' ``CmdMsg`` for k,
feeds the run metrics (:class:`corral.metrics.Metrics`, the same accumulator as
the in-process run) and integrates the plants over [t, t + dt] with the torques
held (:meth:`world.core.World.advance` on the same stacked float64 array as the
in-process run, so the lockstep digest agrees bit for bit).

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
import math
import time
from pathlib import Path

import numpy as np

from agent.barriers import safety_terms
from agent.graph import build_graph
from agent.setup import geometry_of
from corral.inproc import barrier_names, build_links
from corral.metrics import Metrics, percentiles
from corral.node import Node, Stop
from corral.node_conf import NodeConf
from wire.keys import agent_proc
from wire.messages import CmdMsg, CtlMsg, ReportMsg, TickMsg
from wire.scenario import Scenario
from world.core import World
from world.supervision import Supervision

__all__ = ["WorldLoop"]

# the world process's logger (its log lines keep the name they always had)
log = logging.getLogger("world.node")


def _clean(x: object) -> object:
    """JSON-safe copy of a summary: non-finite floats become None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        return _clean(x.item())
    return x


class WorldLoop:
    """The world process's state and loops."""

    def __init__(self, node: Node, sc: Scenario, conf: NodeConf, expect: list[str], out: Path | None,
                 sink: object | None = None, expect_alive: list[str] = ()) -> None:
        self.node, self.sc, self.conf, self.out = node, sc, conf, out
        self.sink = sink  # the run's Rerun/MCAP sink (corral.viz), fed every recorded tick
        self.schedules = {ci: ln.schedule for ci, ln in build_links(sc)}
        self.world = World(sc)
        self.dt = sc.run.control_period_s
        self.n = int(round(sc.run.duration_s / self.dt))
        self.ids = sc.follower_ids
        self.index = {fid: i for i, fid in enumerate(self.ids)}
        self.W = build_graph(sc).containment_matrix()
        self.names = barrier_names(sc)
        self.geom = geometry_of(sc)
        self.metrics = Metrics(list(self.ids), self.names, self.dt)
        self.sup = Supervision(node, sc, expect, expect_alive)
        self.cmds: dict[int, CmdMsg] = {}
        self.m, self.d = len(self.ids), sc.dof
        self.tau_held = np.zeros((self.m, self.d))
        self.stale_cmds = 0
        self.deadline_misses = 0
        self.jitter_ns: list[int] = []
        self.tick_ns: list[int] = []
        self.loop_t0 = 0.0
        self.k = 0
        self.rec: dict[str, list] = {k: [] for k in ("t", "q", "dq", "target", "leaders", "obstacles", "s", "err", "tau", "mode")}
        inb, keys = node.inbound, node.keys
        inb.subscribe(keys.all_cmds, "cmd")
        inb.subscribe(keys.all_ctl, "ctl")
        inb.liveliness(keys.all_alive, "alive")
        node.declare(keys.tick)
        node.declare(keys.ctl("world"))

    # -- inbound -----------------------------------------------------------------------
    def handle(self, tag: str, key: str, data: bytes) -> None:
        codec = self.node.codec
        if tag == "cmd":
            cmd = codec.decode(data, (CmdMsg, CtlMsg), key)
            if isinstance(cmd, CtlMsg):
                if cmd.what == "ready":
                    self.sup.on_ready(cmd.hdr.sender)
                return
            if cmd is None:
                return
            if cmd.agent_id not in self.index or len(cmd.tau) != self.d or len(cmd.s) != len(self.names):
                codec.reject("shape", key)
                return
            cur = self.cmds.get(cmd.agent_id)
            if cur is None or cmd.hdr.seq > cur.hdr.seq:
                self.cmds[cmd.agent_id] = cmd
        elif tag == "ctl":
            msg = codec.decode(data, CtlMsg, key)
            if msg is None or msg.hdr.sender == "world":
                return
            if msg.what == "ready":
                self.sup.on_ready(msg.hdr.sender)
            elif msg.what == "abort":
                raise Stop(f"abort from {msg.hdr.sender}" + (f": {msg.reason}" if msg.reason else ""), 0)
        elif tag == "alive":
            self.sup.on_liveliness(key, data, self.k)

    def _drain(self, timeout_s: float) -> None:
        item = self.node.inbound.get(timeout_s)
        while item is not None:
            self.handle(*item)
            item = self.node.inbound.get(0)

    # -- start -------------------------------------------------------------------------
    def handshake(self) -> float:
        """Ping until every expected process is alive and ready; returns the start time."""
        timeout = self.conf.wait_timeout_s * 3
        t0 = time.monotonic()
        next_ping = 0.0
        while not self.sup.all_ready():
            now = time.monotonic()
            if now >= next_ping:  # on the tick key too: followers answer once that path works
                self.node.ctl("ping")
                self.node.put(self.node.keys.tick, CtlMsg(self.node.hdr(-1), "ping"))
                next_ping = now + 0.02
            self._drain(max(next_ping - now, 0.001))
            if time.monotonic() - t0 > timeout:
                raise Stop(f"world: not ready within {timeout:g} s: {', '.join(self.sup.missing())}", 1)
        lead_s = 0.0 if self.conf.clock == "lockstep" else 0.2
        t_start = time.time() + lead_s
        self.node.ctl("start", t0_wall=t_start, value=self.n)
        log.info("start: %d ticks, %s clock, %d processes ready after %.2f s", self.n, self.conf.clock,
                 len(self.sup.ready), time.monotonic() - t0)
        return t_start

    # -- one tick ------------------------------------------------------------------------
    def publish_tick(self, k: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        w, t = self.world, k * self.dt
        lp = w.leaders.at_tick(k)[0].copy()
        ob = tuple(a.copy() for a in w.obstacles.at_tick(k))
        self.node.put(self.node.keys.tick, TickMsg(self.node.hdr(k), t, w.q.tolist(), w.dq.tolist(), ob[0].tolist(),
                                                   ob[1].tolist(), ob[2].tolist()))
        return lp, ob

    def _true_s(self, ob_p: np.ndarray) -> np.ndarray:
        """s_k of every follower and barrier at once (m, nb): |q - p|^2 - r^2, then b - a.q."""
        q, g = self.world.q, self.geom
        diff = q[:, None, :] - ob_p[None, :, :]
        s_ob = np.einsum("ijk,ijk->ij", diff, diff) - g.radii[None, :] ** 2
        return np.concatenate([s_ob, g.con_b[None, :] - q @ g.con_a.T], axis=1)

    def close_tick(self, k: int, lp: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray], exact: bool) -> None:
        """Metrics and recording of tick k with the commands held, then advance the plants."""
        w, m = self.world, self.metrics
        taus = np.zeros((self.m, self.d))
        # lockstep: the controllers' own s (same inputs, same bits as the in-process run); realtime: the truth
        s_all = np.zeros((self.m, len(self.names))) if exact else self._true_s(ob[0])
        modes = []
        for i, fid in enumerate(self.ids):
            cmd = self.cmds.get(fid)
            why = self.sup.override(fid, cmd, k, exact)
            if why is not None:  # lost, or silent too long: the safe behaviour drives the plant
                taus[i] = self.sup.brake(w.dq[i])
                modes.append("brake")
                if exact:  # no controller s for this follower: compute it from the true state
                    s_all[i] = safety_terms(w.q[i], w.dq[i], *ob, self.geom)[0]
                if why == "watchdog":
                    self.stale_cmds += 1
                continue
            assert cmd is not None  # override() brakes a follower without any command
            if cmd.hdr.seq != k:
                self.stale_cmds += 1
            taus[i] = cmd.tau
            modes.append(cmd.mode)
            if exact:
                s_all[i] = cmd.s
            if cmd.hdr.seq == k:
                m.step_ns.append(cmd.step_ns)
                if cmd.qp_ns:
                    m.qp_ns.append(cmd.qp_ns)
                m.stale += cmd.stale
        target = self.W @ lp
        err = np.linalg.norm(w.q - target, axis=1)
        m.observe(k * self.dt, s_all, err, modes, taus)
        if k % 10 == 0:
            for key, val in (("t", k * self.dt), ("q", w.q.copy()), ("dq", w.dq.copy()), ("target", target),
                             ("leaders", lp.copy()), ("obstacles", ob[0].copy()), ("s", s_all), ("err", err),
                             ("tau", taus.copy()), ("mode", [x in ("qp", "slack", "brake") for x in modes])):
                self.rec[key].append(val)
            if self.sink is not None:
                frame = {key: val[-1] for key, val in self.rec.items()}
                frame["delay"] = [self.schedules[ci](k * self.dt) for ci in sorted(self.schedules)]
                self.sink.frame(frame)  # type: ignore[attr-defined]
        w.advance(taus)

    def progress(self, k: int) -> None:
        if k % 100 == 0 or k == self.n:
            self.node.ctl("progress", value=self.n, seq=k)

    # -- clocks ----------------------------------------------------------------------------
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
            t0 = time.monotonic()
            while True:
                waiting = [fid for fid in self.ids if self.sup.waiting_for(fid)
                           and (fid not in self.cmds or self.cmds[fid].hdr.seq < k)]
                if not waiting:
                    break
                self._drain(0.05)
                if time.monotonic() - t0 > timeout:
                    names = ", ".join(agent_proc(f) for f in waiting)
                    raise Stop(f"world: tick {k}: no command from {names} within {timeout:g} s", 1)
            self.close_tick(k, lp, ob, exact=True)
            self.progress(k + 1)
            self.sup.check_lockstep(k)  # a lost follower: abort once its plant has been braked

    def run_realtime(self, t_start: float) -> None:
        period = self.dt / self.conf.speed
        self.loop_t0 = time.perf_counter()
        lp, ob = None, None
        for k in range(self.n + 1):
            self.k = k
            wake = t_start + k * period
            while (left := wake - time.time()) > 0:
                self._drain(left)
            self._drain(0)
            late = time.time() - wake
            self.jitter_ns.append(int(late * 1e9))
            if late > period:
                self.deadline_misses += 1
            if lp is not None and ob is not None:
                self.close_tick(k - 1, lp, ob, exact=False)
                self.progress(k)
            if k < self.n:
                lp, ob = self.publish_tick(k)

    # -- the end -------------------------------------------------------------------------
    def linger(self, timeout_s: float = 10.0) -> None:
        """After ``stop``: stay until the others have left (bounded), so that nobody sees the
        world's token vanish before the stop."""
        self.sup.finished = True
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.sup.others_alive():
            try:
                self._drain(0.05)
            except Stop:
                pass

    def report(self, status: str, reason: str) -> ReportMsg:
        node = self.node
        summary = self.metrics.summary()
        summary["safe_behaviour"] = self.sup.summary()
        summary["events"] = self.sup.events
        summary["ticks_done"] = self.metrics.ticks
        jit = percentiles(self.jitter_ns)
        counters = {"published_tick": node.published["TickMsg"], "stale_cmds": self.stale_cmds,
                    "deadline_misses": self.deadline_misses, "brake_ticks": self.sup.brake_ticks,
                    "watchdog_ticks": self.sup.watchdog_ticks,
                    "rejected": node.codec.total_rejected, **node.codec.counts()}
        tick = percentiles(self.tick_ns)
        stats = {"jitter_p50_us": jit["p50"], "jitter_p99_us": jit["p99"], "jitter_max_us": jit["max"],
                 "tick_min_us": tick["min"], "tick_p50_us": tick["p50"], "tick_p99_us": tick["p99"],
                 "loop_wall_s": time.perf_counter() - self.loop_t0 if self.loop_t0 else 0.0}
        return ReportMsg(node.hdr(self.k), "world", "world", status, reason, counters,
                         {k: float(v) for k, v in stats.items() if np.isfinite(v)}, [], self.world.q.tolist(),
                         self.world.dq.tolist(), [], _clean(summary))  # type: ignore[arg-type]

    def write_series(self) -> None:
        if self.out is None or not self.rec["t"]:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(self.out / "timeseries.npz", **{k: np.asarray(v) for k, v in self.rec.items()})
