"""``corral agent``: one follower as its own process on the Zenoh bus.

The launcher starts one per follower; by hand (for instance on another host)::

    corral agent scenarios/paper.toml --id 3 --run-id demo --connect tcp/10.0.0.1:7447
    corral agent scenarios/paper.toml --id 3 --run-id demo --zenoh-config deploy/client.json5

Exit status: 0 after the world's ``stop`` or an ``abort`` from the world or the
launcher (it did its part), 1 when it fails itself (missing input past the wait
timeout, world lost), 2 for a bad scenario or arguments.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from corral.runtime.bus import Bus
from corral.runtime.conf import (
    NodeConf,
    add_node_arguments,
    load_node_scenario,
    node_conf_from_args,
    profiled,
    setup_logging,
)
from corral.runtime.loop import outcome
from corral.runtime.node import Node, Stop, install_signal_handlers
from corral.runtime.process import node_bus, prepare_process
from corral.runtime.settings import Settings
from wire.keys import agent_proc
from wire.scenario import ScenarioError

from .loop import AgentLoop

__all__ = ["main", "run_agent", "build_parser"]

log = logging.getLogger("agent.node")


def run_agent(conf: NodeConf, agent_id: int, env: Settings = Settings(), bus: Bus | None = None,
              rejoin_t0: float | None = None) -> int:
    """Run follower ``agent_id`` until the run ends; returns the exit status.

    ``bus``: an open bus to use (a test's :class:`~corral.runtime.memory.MemoryBus`); by default a
    Zenoh session for ``conf.bus`` is opened and closed here.  ``rejoin_t0``: join a realtime run
    already going (a restart, :class:`~agent.loop.AgentLoop`).
    """
    try:
        sc = load_node_scenario(conf)
    except ScenarioError as exc:
        print(f"corral agent: {exc}", file=sys.stderr)
        return 2
    if agent_id not in sc.follower_ids:
        print(f"corral agent: {agent_id} is not a follower of {conf.scenario}", file=sys.stderr)
        return 2
    proc = agent_proc(agent_id)
    with node_bus(conf, env, bus) as b, Node(proc, conf.run_id, b, report_dir=conf.report_dir,
                                             quiet=env.quiet is not False) as node:
        try:
            loop = AgentLoop(node, sc, agent_id, conf.options, rejoin_t0)
        except ValueError as exc:  # an unreadable --netem-faults file
            print(f"corral agent: {exc}", file=sys.stderr)
            return 2
        node.declare_alive()
        status, reason, code = outcome(loop.run)
        (log.info if code == 0 else log.error)("%s: %s", proc, reason or status)
        try:
            node.report(loop.report(status, reason))
            if status == "ok":
                loop.linger_until_stop(conf.options.wait_timeout_s)
        except Stop as stop:  # a signal while reporting keeps the run's exit status
            log.info("%s: %s", proc, stop.reason)
        if code:
            node.ctl("abort", reason)
    log.info("%s: exit %d (%s)", proc, code, status)
    return code


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral agent", description="Run one follower agent node on the Zenoh bus.")
    p.add_argument("--id", type=int, required=True, help="follower id in the scenario")
    p.add_argument("--rejoin", type=float, default=None, metavar="T0_WALL",
                   help="realtime: join the run already going that started at wall time T0_WALL (a restart)")
    add_node_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    proc = agent_proc(args.id)
    setup_logging(args.log_level, proc)
    env = prepare_process(os.environ)
    if env is None:
        return 2
    install_signal_handlers()
    try:
        return profiled(proc, lambda: run_agent(node_conf_from_args(args, env), args.id, env, rejoin_t0=args.rejoin), env)
    except Stop as stop:  # signal during setup
        log.info("%s", stop.reason)
        return stop.code


if __name__ == "__main__":
    sys.exit(main())
