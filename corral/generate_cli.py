"""``corral generate --seed N --out FILE``: write one generated scenario (see :mod:`corral.generate`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wire.scenario import ScenarioError, loads_scenario

from .generate import generate_toml

__all__ = ["main", "write_generated"]


def write_generated(seed: int, out: Path, duration_s: float = 120.0, followers: int | None = None) -> Path:
    """Generate the scenario of ``seed``, check it against the scenario contract, write it to ``out``.

    Raises
    ------
    ScenarioError
        If the generated text does not load (a generator bug: nothing is written).
    """
    text = generate_toml(seed, duration_s, followers)
    loads_scenario(text, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral generate", description="Write a seeded random scenario (valid, non-trivial).")
    p.add_argument("--seed", type=int, required=True, help="the seed: the same seed gives the same file")
    p.add_argument("--out", default="-", help="scenario file to write (default: - = standard output)")
    p.add_argument("--duration", type=float, default=120.0,
                   help="run.duration_s; the obstacle encounters are timed inside it (default 120)")
    p.add_argument("--followers", type=int, default=None,
                   help="the number of followers (default: drawn, 3-12); e.g. 50 for a scale test")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if not args.duration > 0 or args.duration != args.duration or args.duration == float("inf"):
        print(f"corral generate: --duration: must be a finite number > 0, got {args.duration}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"corral generate: --seed: must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    if args.followers is not None and args.followers < 1:
        print(f"corral generate: --followers: must be >= 1, got {args.followers}", file=sys.stderr)
        return 2
    try:
        if args.out == "-":
            text = generate_toml(args.seed, args.duration, args.followers)
            loads_scenario(text, "<generated>")
            sys.stdout.write(text)
        else:
            write_generated(args.seed, Path(args.out), args.duration, args.followers)
    except ScenarioError as exc:  # the generator broke the contract: say so, write nothing
        print(f"corral generate: seed {args.seed}: invalid scenario: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"corral generate: {args.out}: cannot write: {exc.strerror}", file=sys.stderr)
        return 2
    return 0
