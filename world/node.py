"""``corral world``: the true plants, obstacles and the run's clock, as a process.

This module is the process: command line, scenario, bus node, the exit status.
The tick loop it runs is :class:`world.loop.WorldLoop` (lockstep or realtime clock,
the start handshake, the end-of-run report); which processes are alive and ready,
and the safe behaviour of a lost follower (the brake; a lockstep run then aborts
with exit status 3), are :mod:`world.supervision`.  The observability sink (Rerun,
MCAP) belongs to the application: ``corral world`` (:mod:`corral.world_cli`) passes a
factory for it, so this layer never imports a viewer.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Callable, Protocol

from runtime.bus import Bus
from runtime.conf import (
    NodeConf,
    add_node_arguments,
    load_node_scenario,
    node_conf_from_args,
    profiled,
    setup_logging,
)
from runtime.node import Node, Stop, install_signal_handlers
from runtime.process import node_bus, prepare_process
from runtime.settings import Settings
from wire.keys import agent_proc
from wire.scenario import Scenario, ScenarioError
from world.loop import WorldLoop
from world.supervision import ABORTED_LOST

__all__ = ["run_world", "main", "build_parser", "Sink", "SinkFactory"]

log = logging.getLogger("world.node")


class Sink(Protocol):
    """A live sink of recorded frames (Rerun, MCAP)."""

    def frame(self, frame: dict) -> None: ...

    def close(self) -> None: ...


#: (scenario, run directory, parsed arguments, environment) -> the run's sink, or None
SinkFactory = Callable[[Scenario, Path, argparse.Namespace, Settings], "Sink | None"]


def run_world(conf: NodeConf, sc: Scenario, expect: list[str], out: Path | None, env: Settings = Settings(),
              expect_alive: list[str] = (), sink: Sink | None = None, bus: Bus | None = None) -> int:
    """Run the world of ``sc`` (loaded from ``conf`` once, by the caller) to the end; returns the exit status.

    ``expect_alive``: processes whose liveliness token tick 0 waits for (no ``ready``);
    ``sink``: fed every recorded frame (the caller closes it); ``bus``: see :func:`agent.process.node.run_agent`.
    """
    status, reason, code = "ok", "", 0
    with node_bus(conf, env, bus) as b, Node("world", conf.run_id, b, report_dir=conf.report_dir,
                                             quiet=env.quiet is not False) as node:
        loop = WorldLoop(node, sc, conf.options, expect, out, sink.frame if sink is not None else None,
                         expect_alive=list(expect_alive))
        node.declare_alive()
        try:
            t_start = loop.handshake()
            if conf.options.clock == "lockstep":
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


def _open(factory: SinkFactory | None, sc: Scenario, out: Path | None, args: argparse.Namespace,
          env: Settings) -> Sink | None:
    """The run's sink, if there is a factory, a run directory and a viewer; never fails the run for it."""
    if factory is None or out is None or args.viewer == "off":
        return None
    try:
        return factory(sc, out, args, env)
    except (ImportError, OSError, RuntimeError, ValueError) as exc:  # the sink is an extra
        log.warning("no viewer/recording sink: %s", exc)
        return None


def main(argv: list[str] | None = None, sink_factory: SinkFactory | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    env = prepare_process(os.environ)
    if env is None:
        return 2
    conf = node_conf_from_args(args, env)
    install_signal_handlers()
    try:
        sc = load_node_scenario(conf)
        if args.leaders is not None:
            from .leaders import leaders_proc, run_leaders

            ids = sc.leader_ids if args.leaders == "all" else [int(x) for x in args.leaders.split(",")]
            setup_logging(args.log_level, leaders_proc(ids, sc.leader_ids))
            return run_leaders(conf, sc, ids, env)
        setup_logging(args.log_level, "world")
        expect = [x for x in args.expect.split(",") if x] or [agent_proc(f.id) for f in sc.follower] + ["leaders"]
        expect_alive = [x for x in args.expect_alive.split(",") if x]
        out = Path(args.out) if args.out else None
        sink = _open(sink_factory, sc, out, args, env)
        try:
            return profiled("world", lambda: run_world(conf, sc, expect, out, env, expect_alive, sink), env)
        finally:
            if sink is not None:
                try:
                    sink.close()
                except Stop:  # a signal during clean-up keeps the run's exit status
                    log.warning("interrupted while closing the sink")
    except ScenarioError as exc:
        print(f"corral world: {exc}", file=sys.stderr)
        return 2
    except Stop as stop:
        log.info("%s", stop.reason)
        return stop.code


if __name__ == "__main__":
    sys.exit(main())
