"""The ``corral`` command line: subcommands dispatch lazily to their modules."""

from __future__ import annotations

import sys

SUBCOMMANDS = {
    "run": ("corral.run_cli", "Run a scenario (in-process or as Zenoh processes)."),
    "design": ("corral.design.cli", "Certify control gains against the scenario's delays (LMI)."),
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
