"""``corral check SCENARIO``: the derived safety margins and every passage they close, before a run.

Prints the margins of ``agent.safety.checks.check_scenario`` (observer bound, sampling
margin, obstacle motion, delay bound, ...), one row per passage that the inflated
safe sets close (place and time of the narrowest gap), and whether the scenario
can be made safe at all.  Exit status 0 = possible, 1 = impossible, 2 = bad input.
``--json`` prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from rich.console import Console
from rich.table import Table

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="corral check", description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--json", action="store_true", help="print the check as JSON")
    args = ap.parse_args(argv)
    from agent.safety.checks import check_scenario
    from wire.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    res = check_scenario(sc)
    if args.json:
        print(json.dumps(asdict(res), indent=2))
        return 1 if res.impossible else 0
    con = Console(width=140)
    t = Table(title=f"derived margins: {args.scenario}")
    t.add_column("margin")
    t.add_column("value", justify="right")
    for name, value in res.margins.items():
        t.add_row(name, f"{value:.4g}")
    con.print(t)
    if res.passages:
        p = Table(title=f"{len(res.passages)} passages closed by the inflated safe sets")
        for col in ("where", "t s", "gap", "needed"):
            p.add_column(col, justify="right" if col != "where" else "left")
        for pa in res.passages:
            p.add_row(pa.where, "static" if pa.t_s is None else f"{pa.t_s:.1f}", f"{pa.gap:.3g}", f"{pa.needed:.3g}")
        con.print(p)
    else:
        con.print("no passage is closed by the inflated safe sets")
    for note in res.notes:
        con.print(f"note: {note}")
    if res.impossible:
        con.print(f"[bold red]impossible[/]: {res.reason}")
        return 1
    con.print("[green]possible[/]: no reason found why a filter could not keep this scenario safe")
    return 0


if __name__ == "__main__":
    sys.exit(main())
