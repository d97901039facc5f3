"""``corral agent``: one follower as its own process on the Zenoh bus.

The launcher starts one per follower; by hand (for instance on another host)::

    corral agent scenarios/paper.toml --id 3 --run-id demo --connect tcp/10.0.0.1:7447
    corral agent scenarios/paper.toml --id 3 --run-id demo --zenoh-config deploy/client.json5

``--id`` repeated (``--id 3 --id 4``; the launcher's ``--agents-per-process K``) hosts several
followers in one process for scale: one bus session, each follower its own node (its own name,
liveliness token, subscriptions and report) and loop, in a thread of its own.

Exit status: 0 after the world's ``stop`` or an ``abort`` from the world or the
launcher (it did its part), 1 when it fails itself (missing input past the wait
timeout, world lost), 2 for a bad scenario or arguments.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from typing import Callable

from agent.process.loop import AgentLoop
from runtime.bus import Bus
from runtime.clock import set_realtime_priority
from runtime.conf import (
    BESIDE_RT_PRIORITY,
    NodeConf,
    add_node_arguments,
    load_node_scenario,
    node_conf_from_args,
    profiled,
    setup_logging,
)
from runtime.loop import outcome
from runtime.node import Node, Stop, install_signal_handlers
from runtime.process import node_bus, prepare_process
from runtime.settings import Settings
from wire.codec import encode, header
from wire.keys import agent_proc, group_proc
from wire.messages import CtlMsg
from wire.scenario import ScenarioError

__all__ = ["build_parser", "main", "run_agent", "run_agents"]

log = logging.getLogger("agent.process.node")


def run_agent(conf: NodeConf, agent_id: int, env: Settings = Settings(), bus: Bus | None = None,
              on_node: Callable[[Node], None] | None = None, hosted: int = 1, rejoin_t0: float | None = None) -> int:
    """Run follower ``agent_id`` until the run ends; returns the exit status.

    ``bus``: an open bus to use (a test's :class:`~runtime.memory.MemoryBus`, or the session a
    process hosting several followers shares); by default a Zenoh session for ``conf.bus`` is opened
    and closed here.  ``on_node`` is called with the follower's node once it exists; ``hosted``: how
    many followers this process hosts (its report's process figures are the whole process's).
    ``rejoin_t0``: join a realtime run already going (a restart, :class:`~agent.process.loop.AgentLoop`).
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
        loop.hosted = hosted
        if on_node is not None:
            on_node(node)
        node.declare_alive()
        status, reason, code = outcome(loop.run)
        (log.info if code == 0 else log.error)("%s: %s", proc, reason or status)
        try:
            node.report(loop.report(status, reason))
            if status == "ok":
                loop.linger_until_stop(conf.options.wait_timeout_s)
        except Stop as stop:  # a signal while reporting keeps the run's exit status
            log.info("%s: %s", proc, stop.reason)
        # a failed follower ends a lockstep run (it can go no further without it) and a start it never
        # reached; in a realtime run that is going it ends alone: the world sees its token vanish and
        # brakes its plant, as for a kill (in a 1 h soak a restarted follower that got no measurement
        # in 20 s would otherwise abort the whole swarm's run)
        running = conf.options.clock == "realtime" and loop.loop_started
        if code and not running:
            node.ctl("abort", reason)
        elif code:
            log.warning("%s: failed in a running realtime run: leaving it, not aborting it", proc)
    log.info("%s: exit %d (%s)", proc, code, status)
    return code


def run_agents(conf: NodeConf, agent_ids: list[int], env: Settings = Settings(), bus: Bus | None = None) -> int:
    """Several followers in this process, one thread each on one shared bus; the worst exit status.

    A signal (:class:`Stop` in the main thread) is passed to every follower as an ``abort`` queued
    on its own node only (nobody else on the bus sees it), so each ends as it would alone.
    """
    nodes: list[Node] = []
    lock = threading.Lock()
    codes: dict[int, int] = {}

    def register(node: Node) -> None:
        with lock:
            nodes.append(node)

    # the main thread waits on these, not on Thread.join: a signal's Stop raised inside join() can leave
    # is_alive() False for a thread still running (CPython 3.11), and the shared session was then closed
    # under a follower that was still reporting ("session closed", exit 1) or still in Zenoh's code at
    # interpreter exit (glibc "FATAL: exception not rethrown", SIGABRT): both seen in test_agent_group
    done = {aid: threading.Event() for aid in agent_ids}

    def body(aid: int) -> None:
        try:
            codes[aid] = run_agent(conf, aid, env, shared, on_node=register, hosted=len(agent_ids))
        except Exception:  # a follower's bug must not leave the others' threads orphaned silently
            log.exception("%s: failed", agent_proc(aid))
            codes[aid] = 1
        finally:
            done[aid].set()

    with node_bus(conf, env, bus) as shared:
        threads = [threading.Thread(target=body, args=(aid,), name=agent_proc(aid), daemon=True) for aid in agent_ids]
        for t in threads:
            t.start()
        try:
            for aid in agent_ids:
                while not done[aid].wait(0.2):
                    pass
        except Stop as stop:
            log.info("%s: passing it to %d followers", stop.reason, len(nodes))
            with lock:
                for node in nodes:
                    abort = encode(CtlMsg(header("launcher", 0, -1, 0.0), "abort", reason=stop.reason))
                    node.inbound.q.put(("ctl", node.keys.ctl("launcher"), abort))
            # wait for every follower to report before the shared session closes; a further signal
            # (Stop again) must not cut the wait short: a follower still reporting on a closed session
            # died with "session closed" and took the process down with it (seen once in .ci/run)
            deadline = time.monotonic() + conf.options.wait_timeout_s
            for aid in agent_ids:
                while not done[aid].is_set() and time.monotonic() < deadline:
                    try:
                        done[aid].wait(0.2)
                    except Stop:
                        pass
    return max((codes.get(aid, 1) for aid in agent_ids), default=0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral agent", description="Run follower agent node(s) on the Zenoh bus.")
    p.add_argument("--id", type=int, action="append", required=True,
                   help="follower id in the scenario (repeat to host several followers in this process)")
    p.add_argument("--rejoin", type=float, default=None, metavar="T0_WALL",
                   help="realtime: join the run already going that started at wall time T0_WALL (a restart; "
                   "one follower)")
    add_node_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    ids: list[int] = args.id
    if len(set(ids)) != len(ids):
        print(f"corral agent: --id: repeated ids {sorted(ids)}", file=sys.stderr)
        return 2
    proc = agent_proc(ids[0]) if len(ids) == 1 else group_proc(ids)
    setup_logging(args.log_level, proc)
    env = prepare_process(os.environ)
    if env is None:
        return 2
    install_signal_handlers()
    try:
        if len(ids) > 1:
            if args.rejoin is not None:
                print("corral agent: --rejoin restarts one follower (one --id)", file=sys.stderr)
                return 2
            return profiled(proc, lambda: run_agents(node_conf_from_args(args, env), ids, env), env)
        conf = node_conf_from_args(args, env)
        if args.rejoin is not None and conf.options.rt_priority > 0:
            # a restart into a running FIFO swarm: its start-up (margins, warm-up, session) below the loops but
            # above the normal policy, or a saturated host starves it for tens of seconds (docs/soak.md)
            set_realtime_priority(min(BESIDE_RT_PRIORITY, conf.options.rt_priority))
        return profiled(proc, lambda: run_agent(conf, ids[0], env, rejoin_t0=args.rejoin), env)
    except Stop as stop:  # signal during setup
        log.info("%s", stop.reason)
        return stop.code


if __name__ == "__main__":
    sys.exit(main())
