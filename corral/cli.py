"""The ``corral`` command line: subcommands dispatch lazily to their modules."""

from __future__ import annotations

import sys

SUBCOMMANDS = {
    "run": ("corral.run_cli", "Run a scenario (in-process or as Zenoh processes)."),
    "design": ("corral.design.cli", "Certify control gains against the scenario's delays (LMI)."),
    "agent": ("agent.process.node", "Run one follower agent node by hand (Zenoh)."),
    "world": ("corral.world_cli", "Run the world node by hand (Zenoh)."),
    "router": ("runtime.router", "Run the Zenoh router a run's nodes connect to (by hand, or several hosts)."),
    "pki": ("corral.pki", "Issue the CA and per-process certificates of a secure deployment."),
    "acl": ("runtime.acl", "Write the router's access control for a scenario and run id (JSON)."),
    "replay": ("corral.replay_cli", "Replay DIR/recording.mcap into Rerun or onto the bus."),
    "report": ("corral.report_cli", "Write the paper-figure PNGs and a markdown summary for a run."),
    "compare": ("corral.compare_cli", "Compare several runs in one table and one set of plots."),
    "generate": ("corral.generate_cli", "Write a seeded random scenario (valid, non-trivial)."),
    "campaign": ("corral.campaign_cli", "Run many (generated) scenarios in-process; one table, campaign.json."),
    "soak": ("corral.soak_cli", "A realtime run under a seeded fault schedule (kills, pauses, netem, garbage); soak.json."),
    "check": ("corral.check_cli", "Derived safety margins and the passages they close, before a run."),
}


def _usage() -> str:
    lines = ["usage: corral <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"corral: unknown command {name!r}\n{_usage()}", file=sys.stderr)
        return 2
    import importlib

    module = importlib.import_module(SUBCOMMANDS[name][0])
    return int(module.main(rest) or 0)


#: node processes that leave by ``os._exit`` once everything is written (see :func:`_leave`)
HARD_EXIT = frozenset({"agent"})


def _leave(code: int) -> None:
    """Flush the logs and streams, then ``os._exit``: no interpreter finalisation.

    An agent process holds a Zenoh session whose native threads call into Python.  When one of
    them was waiting for the GIL as the interpreter finalised, CPython ended it with
    ``pthread_exit``, the forced unwind met a frame that does not let it through, and glibc
    aborted the process ("FATAL: exception not rethrown", SIGABRT) after the agent had written
    its report and said "exit 0" (tests/integration/test_agent_group.py, about 1 run in 10 on
    a loaded host).  Everything an agent writes is written before ``main`` returns (reports,
    profiles, logs); nothing is left for ``atexit``.
    """
    import logging
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


if __name__ == "__main__":
    status = main()
    if sys.argv[1:2] and sys.argv[1] in HARD_EXIT:
        _leave(status)
    sys.exit(status)
