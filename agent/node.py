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
import sys
import time

from corral.node import Node, Stop, install_signal_handlers
from corral.node_conf import NodeConf, add_node_arguments, load_node_scenario, node_conf_from_args, profiled, \
    setup_logging
from wire.keys import agent_proc
from wire.messages import CtlMsg
from wire.scenario import ScenarioError

from .loop import AgentLoop, LoopConf

__all__ = ["main", "run_agent", "build_parser"]

log = logging.getLogger("agent.node")


def _wait_stop(node: Node, loop: AgentLoop, timeout_s: float) -> None:
    """After the last tick, stay (token alive) until the world says stop."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = node.inbound.get(0.1)
        if item is None:
            continue
        tag, key, data = item
        if tag == "ctl":
            msg = node.codec.decode(data, CtlMsg, key)
            if msg is not None and msg.what in ("stop", "abort"):
                return
        elif tag != "alive" or key.rsplit("/", 1)[-1] != "world" or data != b"-":
            loop.handle(tag, key, data)
        else:
            return
    log.warning("no stop from the world within %.0f s after the last tick", timeout_s)


def run_agent(conf: NodeConf, agent_id: int) -> int:
    """Run follower ``agent_id`` until the run ends; returns the exit status."""
    try:
        sc, imp = load_node_scenario(conf)
    except ScenarioError as exc:
        print(f"corral agent: {exc}", file=sys.stderr)
        return 2
    if agent_id not in sc.follower_ids:
        print(f"corral agent: {agent_id} is not a follower of {conf.scenario}", file=sys.stderr)
        return 2
    proc = agent_proc(agent_id)
    node = Node(proc, conf.run_id, conf.bus, report_dir=conf.report_dir)
    loop = AgentLoop(node, sc, agent_id, LoopConf(conf.clock, conf.speed, conf.wait_timeout_s), imp)
    node.declare_alive()
    status, reason, code = "ok", "", 0
    try:
        try:
            loop.run()
        except Stop as stop:
            status, reason, code = ("aborted" if stop.code == 0 else "failed"), stop.reason, stop.code
            (log.info if stop.code == 0 else log.error)("%s: %s", proc, stop.reason)
        try:
            node.report(loop.report(status, reason))
            if status == "ok":
                _wait_stop(node, loop, conf.wait_timeout_s)
        except Stop as stop:
            log.info("%s: %s", proc, stop.reason)
        if code:
            node.ctl("abort", reason)
    finally:
        node.close()
    log.info("%s: exit %d (%s)", proc, code, status)
    return code


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral agent", description="Run one follower agent node on the Zenoh bus.")
    p.add_argument("--id", type=int, required=True, help="follower id in the scenario")
    add_node_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    setup_logging(args.log_level, agent_proc(args.id))
    install_signal_handlers()
    try:
        return profiled(agent_proc(args.id), lambda: run_agent(node_conf_from_args(args), args.id))
    except Stop as stop:  # signal during setup
        log.info("%s", stop.reason)
        return stop.code


if __name__ == "__main__":
    sys.exit(main())
