"""``corral world``: the true plants, obstacles and the run's clock, as a process.

This module is the process: command line, scenario, bus node, the observability
sink, the exit status.  The tick loop it runs is :class:`world.loop.WorldLoop`
(lockstep or realtime clock, the start handshake, the end-of-run report); which
processes are alive and ready, and the safe behaviour of a lost follower (the
brake; a lockstep run then aborts with exit status 3), are :mod:`world.supervision`.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from corral.node import Node, Stop, install_signal_handlers
from corral.node_conf import NodeConf, add_node_arguments, load_node_scenario, node_conf_from_args, profiled, \
    setup_logging
from wire.keys import agent_proc
from wire.scenario import Scenario, ScenarioError
from world.loop import WorldLoop
from world.supervision import ABORTED_LOST

__all__ = ["run_world", "main", "build_parser"]

log = logging.getLogger("world.node")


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
