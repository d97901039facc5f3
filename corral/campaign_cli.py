"""``corral campaign``: generate (or take) many scenarios, run them all in-process, one table.

::

    corral campaign --generate 50 --duration 120 --transport inproc --out DIR [--filter F] [--seed S] [--jobs J]
    corral campaign FILE... --out DIR [--duration S] [--filter F]

Writes ``DIR/scenarios/gen-NNNN.toml`` (generated files), ``DIR/runs/<name>/`` (each
run's ``summary.json`` and ``timeseries.npz``) and ``DIR/campaign.json``.  Exit status:
0 when no scenario the pre-run check calls possible violated and no worker failed,
1 otherwise, 2 for bad input.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from wire.scenario import FILTER_NAMES, ScenarioError, load_scenario

from .campaign import Job, campaign_record, run_all, write_record
from .generate_cli import write_generated

__all__ = ["main", "print_table"]

FILTERS = FILTER_NAMES


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


class _Bad(Exception):
    """Bad command-line input: one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral campaign", description="Run many scenarios in-process; one table, DIR/campaign.json.")
    p.add_argument("files", nargs="*", help="scenario files to run (besides or instead of --generate)")
    p.add_argument("--generate", type=int, default=0, metavar="N", help="generate N scenarios (seeds S .. S+N-1)")
    p.add_argument("--seed", type=int, default=1, help="first generator seed (default 1)")
    p.add_argument("--duration", type=float, help="override run.duration_s (generated files: default 120)")
    p.add_argument("--transport", default="inproc", help="inproc (the only transport a campaign runs on)")
    p.add_argument("--filter", help=f"run every scenario with this filter ({', '.join(FILTERS)})")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: the number of cores)")
    p.add_argument("--out", required=True, help="campaign directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    p.add_argument("--log-level", default="WARNING")
    return p


def _jobs(args: argparse.Namespace) -> list[Job]:
    if args.transport != "inproc":
        raise _Bad(f"--transport: a campaign runs in-process only, got {args.transport!r}")
    if args.filter is not None and args.filter not in FILTERS:
        raise _Bad(f"--filter: must be one of {', '.join(FILTERS)}, got {args.filter!r}")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise _Bad(f"--duration: must be a finite number > 0, got {args.duration}")
    if args.jobs < 1:
        raise _Bad(f"--jobs: must be >= 1, got {args.jobs}")
    if args.generate < 0 or args.seed < 0:
        raise _Bad("--generate and --seed must be >= 0")
    if not args.files and not args.generate:
        raise _Bad("nothing to run: give scenario files or --generate N")
    out = Path(args.out)
    files = [Path(f) for f in args.files]
    for f in files:  # bad input stops the campaign before anything runs
        sc = load_scenario(f)
        if args.duration is not None and sc.run.control_period_s > args.duration:
            raise _Bad(f"--duration: {args.duration} is shorter than {f}'s control period")
    for seed in range(args.seed, args.seed + args.generate):
        files.append(write_generated(seed, out / "scenarios" / f"gen-{seed:04d}.toml", args.duration or 120.0))
    names: set[str] = set()
    jobs = []
    for i, f in enumerate(files):
        name = f.stem if f.stem not in names else f"{i:03d}-{f.stem}"
        names.add(name)
        jobs.append(Job(i, str(f), str(out / "runs" / name), args.duration, args.filter))
    return jobs


def _fmt(x: object, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def print_table(record: dict, console: Console | None = None) -> None:
    """One row per scenario, then the summary line."""
    console = console or Console(width=max(Console().width, 160))
    t = Table(title=f"campaign (filter={record['filter'] or 'file'}, duration={_fmt(record['duration_s']) if record['duration_s'] else 'file'})")
    for col in ("file", "seed", "model", "followers", "min s", "violations", "containment err mean / max",
                "bound / excess", "QP infeasible", "slack", "verdict"):
        t.add_column(col, justify="left" if col in ("file", "model") else "right", no_wrap=True)
    for r in record["scenarios"]:
        name = Path(r["file"]).name
        if r["error"] is not None:
            t.add_row(name, *["-"] * 9, "[red]error[/red]")
            continue
        v = r["violations"]
        t.add_row(name, _fmt(r["seed"]), r["model"], _fmt(r["followers"]),
                  f"[red]{_fmt(r['min_s'])}[/red]" if r["min_s"] is not None and r["min_s"] <= 0 else _fmt(r["min_s"]),
                  f"[red]{v}[/red]" if v else str(v),
                  f"{_fmt(r['containment_error'])} / {_fmt(r['containment_error_max'])}",
                  f"{_fmt(r.get('containment_bound'))} / {_fmt(r.get('containment_excess'))}",
                  _fmt(r["infeasible"]), _fmt(r["slack"]),
                  _verdict(r))
    console.print(t)
    for r in record["scenarios"]:
        if r["error"] is not None:
            console.print(f"[red]error[/red] {r['file']}: {r['error']}")
        elif r["impossible"] or r.get("verdict") == "unknown":
            console.print(f"{'impossible' if r['impossible'] else 'unknown'} {r['file']}: {r['reason']}")
    console.print(summary_line(record), soft_wrap=True)


def _verdict(r: dict) -> str:
    """The pre-run verdict: the reference filter's certificate, else the torque filters' impossibility check."""
    if r.get("verdict"):
        return {"valid": "[green]valid[/green]", "impossible": "[red]impossible[/red]"}.get(r["verdict"], r["verdict"])
    return "?" if r["impossible"] is None else ("impossible" if r["impossible"] else "possible")


def summary_line(record: dict) -> str:
    rows = record["scenarios"]
    ran = [r for r in rows if r["error"] is None]
    rate = record["violation_rate"]
    violated_possible = [r for r in ran if r["violations"] > 0 and not r["impossible"]]
    return (f"{len(rows)} scenarios: {len(record['violated'])} violated"
            f" (rate {'-' if rate is None else f'{rate:.2f}'}; {len(violated_possible)} of them not called impossible),"
            f" {len(record['impossible'])} impossible, {len(record['errors'])} errors,"
            f" {sum(r['violations'] for r in ran)} violating pairs in all;"
            f" containment excess median {_fmt(record.get('excess_median'))}; wall {record['wall_s']:.0f} s"
            + ("" if record.get("valid_fraction") is None else
               f"; certified valid {record['valid_fraction']:.0%}, {len(record['violated_valid'])} of them violated"))


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        jobs = _jobs(args)
    except (ScenarioError, _Bad) as exc:
        print(f"corral campaign: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"corral campaign: {args.out}: {exc.strerror}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  disable=args.quiet, transient=False) as bar:
        overall = bar.add_task(f"campaign ({len(jobs)} scenarios, {min(args.jobs, len(jobs))} workers)", total=len(jobs))
        running: dict[int, TaskID] = {}

        def on_tick(index: int, k: int, n: int) -> None:
            if index not in running:
                running[index] = bar.add_task(f"  {Path(jobs[index].file).stem}", total=n)
            bar.update(running[index], completed=k, total=n)

        def on_done(job: Job, row: dict) -> None:
            if job.index in running:
                bar.remove_task(running.pop(job.index))
            bar.advance(overall)

        signal.signal(signal.SIGTERM, _interrupt)
        try:
            rows = run_all(jobs, min(args.jobs, len(jobs)), on_tick=on_tick, on_done=on_done)
        except KeyboardInterrupt:
            bar.stop()
            print("corral campaign: interrupted; the workers were stopped, no campaign.json written", file=sys.stderr)
            return 130
    record = campaign_record(rows, filter_name=args.filter, duration_s=args.duration, wall_s=time.perf_counter() - t0)
    path = write_record(out, record)
    if not args.quiet:
        print_table(record)
        print(f"wrote {path}")
    # a violation counts against the filter unless the scenario was called impossible (or, for the
    # reference filter, not certified: an uncertified run carries no guarantee)
    bad = [r for r in rows if r["error"] is not None
           or (r["violations"] and not r["impossible"] and r.get("verdict") in (None, "valid"))]
    return 1 if bad else 0
