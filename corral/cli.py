"""The ``corral`` command line: subcommands dispatch lazily to their modules."""

from __future__ import annotations

import sys

SUBCOMMANDS = {
    "run": ("corral.run_cli", "Run a scenario (in-process or as Zenoh processes)."),
    "design": ("corral.design.cli", "Certify control gains against the scenario's delays (LMI)."),
    "agent": ("agent.node", "Run one follower agent node by hand (Zenoh)."),
    "world": ("corral.world_cli", "Run the world node by hand (Zenoh)."),
    "router": ("corral.runtime.router", "Run the Zenoh router a run's nodes connect to (by hand, or several hosts)."),
    "pki": ("corral.pki", "Issue the CA and per-process certificates of a secure deployment."),
    "acl": ("corral.runtime.acl", "Write the router's access control for a scenario and run id (JSON)."),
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


if __name__ == "__main__":
    sys.exit(main())
