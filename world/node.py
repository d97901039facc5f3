"""``corral world``: the true plants, obstacles and the run's clock, as a process.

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

Safe behaviour of a lost follower
---------------------------------
When a follower's liveliness token disappears (process killed or crashed) the
world drives its plant with the braking torque ``tau = clip(-K dq, -tau_max,
tau_max)`` (K and tau_max of the scenario's ``[control]``): the plant stops
without any information from the lost controller.  With the realtime clock the
run goes on like that; with the lockstep clock the world applies the brake for
the tick it was waiting on, then aborts the run (exit status 3) with a message
naming the follower -- a lockstep run cannot be the in-process run any more and
must not hang.

Command watchdog (realtime): a follower's last command is held for at most
``CMD_TIMEOUT_TICKS`` ticks; after that (a starved or stuck controller) the world
applies the same brake until a fresh command arrives.  Counted as ``watchdog_ticks``.

Before tick 0 the world pings until every expected process (``--expect``) has a
liveliness token and answered ``ready`` (followers answer only once they have
heard every in-neighbour), and every ``--expect-alive`` process (the bus recorder)
has a liveliness token, then publishes ``start`` with the shared start time.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

from agent.barriers import safety_terms
from agent.graph import build_graph
from agent.setup import geometry_of
from corral.bus import Node, NodeConf, Stop, add_node_arguments, install_signal_handlers, load_node_scenario, \
    node_conf_from_args, profiled, setup_logging
from corral.inproc import barrier_names, build_links
from corral.metrics import Metrics, percentiles
from wire.keys import agent_proc
from wire.messages import CmdMsg, CtlMsg, ReportMsg, TickMsg
from wire.scenario import Scenario, ScenarioError
from world.core import World

__all__ = ["WorldLoop", "run_world", "main", "build_parser"]

log = logging.getLogger("world.node")

ABORTED_LOST = 3  # exit status: lockstep run ended because a follower was lost
#: realtime command watchdog: a follower's last command is held at most this many ticks, then the brake
CMD_TIMEOUT_TICKS = 5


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
        self.expect = set(expect)
        self.expect_alive = set(expect_alive)  # only a liveliness token (no ``ready``): e.g. the bus recorder
        self.alive: set[str] = set()
        self.ready: set[str] = set()
        self.dead: dict[int, int] = {}  # follower id -> tick its token vanished
        self.braked: set[int] = set()
        self.finished = False
        self.cmds: dict[int, CmdMsg] = {}
        self.m, self.d = len(self.ids), sc.dof
        self.tau_held = np.zeros((self.m, self.d))
        self.brake_ticks = 0
        self.watchdog_ticks = 0
        self.stale_cmds = 0
        self.deadline_misses = 0
        self.jitter_ns: list[int] = []
        self.tick_ns: list[int] = []
        self.loop_t0 = 0.0
        self.k = 0
        self.events: list[str] = []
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
                    self.ready.add(cmd.hdr.sender)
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
                self.ready.add(msg.hdr.sender)
            elif msg.what == "abort":
                raise Stop(f"abort from {msg.hdr.sender}" + (f": {msg.reason}" if msg.reason else ""), 0)
        elif tag == "alive":
            proc = key.rsplit("/", 1)[-1]
            if data == b"+":
                self.alive.add(proc)
                return
            self.alive.discard(proc)
            if self.finished:  # leaving after stop is normal
                return
            if proc.startswith("agent-") and int(proc[6:]) in self.index and int(proc[6:]) not in self.dead:
                fid = int(proc[6:])
                self.dead[fid] = self.k
                why = f"{proc} lost (liveliness token gone) at tick {self.k} (t = {self.k * self.dt:.2f} s); " \
                      f"braking its plant: tau = clip(-K dq, +-tau_max)"
                log.error("%s", why)
                self.events.append(why)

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
        while not (self.expect <= self.alive and self.expect <= self.ready and self.expect_alive <= self.alive):
            now = time.monotonic()
            if now >= next_ping:  # on the tick key too: followers answer once that path works
                self.node.ctl("ping")
                self.node.put(self.node.keys.tick, CtlMsg(self.node.hdr(-1), "ping"))
                next_ping = now + 0.02
            self._drain(max(next_ping - now, 0.001))
            if time.monotonic() - t0 > timeout:
                missing = sorted((self.expect - self.alive) | (self.expect - self.ready) | (self.expect_alive - self.alive))
                raise Stop(f"world: not ready within {timeout:g} s: {', '.join(missing)}", 1)
        lead_s = 0.0 if self.conf.clock == "lockstep" else 0.2
        t_start = time.time() + lead_s
        self.node.ctl("start", t0_wall=t_start, value=self.n)
        log.info("start: %d ticks, %s clock, %d processes ready after %.2f s", self.n, self.conf.clock,
                 len(self.ready), time.monotonic() - t0)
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

    def _brake(self, i: int) -> np.ndarray:
        c = self.sc.control
        return np.clip(-c.K * self.world.dq[i], -c.tau_max, c.tau_max)

    def close_tick(self, k: int, lp: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray], exact: bool) -> None:
        """Metrics and recording of tick k with the commands held, then advance the plants."""
        w, m = self.world, self.metrics
        taus = np.zeros((self.m, self.d))
        # lockstep: the controllers' own s (same inputs, same bits as the in-process run); realtime: the truth
        s_all = np.zeros((self.m, len(self.names))) if exact else self._true_s(ob[0])
        modes = []
        for i, fid in enumerate(self.ids):
            cmd = self.cmds.get(fid)
            if fid in self.dead:
                taus[i] = self._brake(i)
                self.brake_ticks += 1
                if fid not in self.braked:  # tell the launcher once the safe behaviour is in force
                    self.braked.add(fid)
                    self.node.ctl("lost", f"{agent_proc(fid)} lost at tick {self.dead[fid]}; brake applied from "
                                  f"tick {k}", value=fid, seq=k)
                modes.append("brake")
                if exact:
                    s_all[i] = safety_terms(w.q[i], w.dq[i], *ob, self.geom)[0]
                continue
            if cmd is None or (not exact and k - cmd.hdr.seq > CMD_TIMEOUT_TICKS):
                # command watchdog (realtime): no command yet, or too old to hold -> brake
                taus[i] = self._brake(i)
                self.watchdog_ticks += 1
                modes.append("brake")
                if exact:
                    s_all[i] = safety_terms(w.q[i], w.dq[i], *ob, self.geom)[0]
                self.stale_cmds += 1
                continue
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
                waiting = [fid for fid in self.ids if fid not in self.dead
                           and (fid not in self.cmds or self.cmds[fid].hdr.seq < k)]
                if not waiting:
                    break
                self._drain(0.05)
                if time.monotonic() - t0 > timeout:
                    names = ", ".join(agent_proc(f) for f in waiting)
                    raise Stop(f"world: tick {k}: no command from {names} within {timeout:g} s", 1)
            self.close_tick(k, lp, ob, exact=True)
            self.progress(k + 1)
            if self.dead and self.brake_ticks:  # the brake has been applied for at least one tick
                lost = ", ".join(agent_proc(f) for f in sorted(self.dead))
                raise Stop(f"lockstep run aborted at tick {k}: {lost} lost (liveliness token gone); "
                           f"safe behaviour (brake) applied to its plant", ABORTED_LOST)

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
        self.finished = True
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.alive & self.expect:
            try:
                self._drain(0.05)
            except Stop:
                pass

    def report(self, status: str, reason: str) -> ReportMsg:
        node = self.node
        summary = self.metrics.summary()
        summary["safe_behaviour"] = {"lost": {str(f): k for f, k in self.dead.items()}, "brake_ticks": self.brake_ticks,
                                     "law": "tau = clip(-K dq, -tau_max, tau_max)"}
        summary["events"] = self.events
        summary["ticks_done"] = self.metrics.ticks
        jit = percentiles(self.jitter_ns)
        counters = {"published_tick": node.published["TickMsg"], "stale_cmds": self.stale_cmds,
                    "deadline_misses": self.deadline_misses, "brake_ticks": self.brake_ticks,
                    "watchdog_ticks": self.watchdog_ticks,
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


def _open_sink(sc: Scenario, out: Path | None, viewer: str, viewer_url: str | None, mcap: bool = True) -> object | None:
    """The same observability sink as the in-process run (DIR/run.rrd, recording.mcap), if available.

    ``mcap=False`` when a bus recorder writes DIR/recording.mcap (one writer per file)."""
    if out is None or viewer == "off":
        return None
    try:
        from corral.run_cli import open_viewer_sink

        return open_viewer_sink(sc, argparse.Namespace(out=str(out), viewer=viewer, viewer_url=viewer_url), mcap=mcap)
    except Exception as exc:  # the sink is an extra: never fail the run for it
        log.warning("no viewer/recording sink: %s", exc)
        return None


def run_world(conf: NodeConf, expect: list[str], out: Path | None, viewer: str = "none",
              viewer_url: str | None = None, expect_alive: list[str] = (), mcap: bool = True) -> int:
    """Run the world until the end of the scenario; returns the exit status.

    ``viewer`` is ``none`` (record DIR/run.rrd and recording.mcap only), ``spawn``,
    ``connect`` (to ``viewer_url``) or ``off`` (no sink at all).  ``expect_alive``: processes
    whose liveliness token tick 0 waits for (no ``ready``); ``mcap=False``: the sink writes no
    recording.mcap (the bus recorder does).
    """
    try:
        sc, _ = load_node_scenario(conf)
    except ScenarioError as exc:
        print(f"corral world: {exc}", file=sys.stderr)
        return 2
    node = Node("world", conf.run_id, conf.bus, report_dir=conf.report_dir)
    sink = _open_sink(sc, out, viewer, viewer_url, mcap=mcap)
    loop = WorldLoop(node, sc, conf, expect, out, sink, expect_alive=expect_alive)
    node.declare_alive()
    status, reason, code = "ok", "", 0
    try:
        try:
            t_start = loop.handshake()
            if conf.clock == "lockstep":
                loop.run_lockstep()
            else:
                loop.run_realtime(t_start)
            node.ctl("stop", seq=loop.k)
            loop.linger()
        except Stop as stop:
            status = "aborted" if stop.code in (0, ABORTED_LOST) else "failed"
            reason, code = stop.reason, stop.code
            (log.warning if stop.code == 0 else log.error)("%s", stop.reason)
            node.ctl("abort", stop.reason, seq=loop.k)
        loop.write_series()
        node.report(loop.report(status, reason))
    finally:
        try:
            if sink is not None:
                sink.close()  # type: ignore[attr-defined]
        except Stop:  # a signal during clean-up keeps the run's exit status
            pass
        except Exception as exc:
            log.warning("closing the sink: %s", exc)
        try:
            node.close()
        except Stop:
            pass
    return code


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral world", description="Run the world node (plants, obstacles, clock).")
    p.add_argument("--expect", default="", help="comma-separated process names to wait for before tick 0 "
                   "(default: agent-<id> for every follower and 'leaders')")
    p.add_argument("--expect-alive", default="", help="comma-separated process names whose liveliness token "
                   "tick 0 also waits for, without a 'ready' (e.g. 'recorder', the bus recorder)")
    p.add_argument("--no-mcap", action="store_true",
                   help="do not write OUT/recording.mcap from the frames (a bus recorder writes it)")
    p.add_argument("--out", default=None, help="run directory for timeseries.npz, run.rrd and recording.mcap")
    p.add_argument("--viewer", choices=["spawn", "connect", "none", "off"], default="none",
                   help="live Rerun viewer (none: only record; off: no recording sink)")
    p.add_argument("--viewer-url", default=None)
    p.add_argument("--leaders", default=None, help="run the leader node instead, hosting these comma-separated ids "
                   "(or 'all')")
    add_node_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    conf = node_conf_from_args(args)
    install_signal_handlers()
    try:
        if args.leaders is not None:
            from .leaders import leaders_proc, run_leaders

            sc, _ = load_node_scenario(conf)
            ids = sc.leader_ids if args.leaders == "all" else [int(x) for x in args.leaders.split(",")]
            setup_logging(args.log_level, leaders_proc(ids, sc.leader_ids))
            return run_leaders(conf, sc, ids)
        setup_logging(args.log_level, "world")
        if args.expect:
            expect = [x for x in args.expect.split(",") if x]
        else:
            expect = [agent_proc(f.id) for f in load_node_scenario(conf)[0].follower] + ["leaders"]
        expect_alive = [x for x in args.expect_alive.split(",") if x]
        return profiled("world", lambda: run_world(conf, expect, Path(args.out) if args.out else None, args.viewer,
                                                   args.viewer_url, expect_alive, mcap=not args.no_mcap))
    except ScenarioError as exc:
        print(f"corral world: {exc}", file=sys.stderr)
        return 2
    except Stop as stop:
        log.info("%s", stop.reason)
        return stop.code


if __name__ == "__main__":
    sys.exit(main())
