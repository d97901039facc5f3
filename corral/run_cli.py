"""``corral run SCENARIO``: run a scenario and write its run directory."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import msgspec

from wire.scenario import Scenario, ScenarioError, load_scenario

__all__ = ["main", "apply_overrides"]

log = logging.getLogger("corral.run")


def apply_overrides(sc: Scenario, args: argparse.Namespace) -> Scenario:
    """--filter/--barrier/--duration/--seed override the file."""
    run, safety = sc.run, sc.safety
    if args.duration is not None:
        if not args.duration > 0:
            raise ScenarioError(f"--duration: must be > 0, got {args.duration}")
        run = msgspec.structs.replace(run, duration_s=float(args.duration))
    if args.seed is not None:
        run = msgspec.structs.replace(run, seed=int(args.seed))
    if getattr(args, "control_period", None) is not None:
        if not args.control_period > 0 or args.control_period > run.duration_s:
            raise ScenarioError(f"--control-period: must be in (0, duration], got {args.control_period}")
        run = msgspec.structs.replace(run, control_period_s=float(args.control_period))
    if args.filter is not None:
        safety = msgspec.structs.replace(safety, filter=args.filter)
    if args.barrier is not None:
        safety = msgspec.structs.replace(safety, barrier=args.barrier)
    return msgspec.structs.replace(sc, run=run, safety=safety)


def run_inproc_cli(sc: Scenario, args: argparse.Namespace) -> dict:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .inproc import run_inproc
    from .output import write_run

    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} ticks"),
        TimeElapsedColumn(), TimeRemainingColumn(), disable=args.quiet, transient=False,
    ) as bar:
        task = bar.add_task(f"inproc {sc.safety.filter}/{sc.safety.barrier}", total=1)

        def progress(k: int, n: int) -> None:
            bar.update(task, completed=k, total=n)

        sink = open_viewer_sink(sc, args)
        try:
            result = run_inproc(sc, progress=progress, on_frame=sink.frame if sink is not None else None)
        finally:
            if sink is not None:
                sink.close()
    write_run(Path(args.out), result.summary, result.series, Path(args.scenario))
    return result.summary


def open_viewer_sink(sc: Scenario, args: argparse.Namespace, mcap: bool = True):  # -> object with frame(dict), close()
    """The Rerun sink for this run (always saves DIR/run.rrd; --viewer spawn|connect URL|none).

    ``mcap=False``: no DIR/recording.mcap from the frames (a bus recorder writes it).
    """
    try:
        from .viz import open_sink
    except ImportError:
        return None
    return open_sink(sc, Path(args.out), args.viewer, args.viewer_url, mcap=mcap)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral run", description="Run a scenario and write DIR/summary.json.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", default="runs/latest", help="run directory (default: runs/latest)")
    p.add_argument("--transport", choices=["inproc", "zenoh"], default="zenoh",
                   help="zenoh: every node its own process on 127.0.0.1 (default); inproc: one process")
    p.add_argument("--filter", choices=["ob-cbf", "n-cbf", "r-cbf", "gp-cbf", "apf", "none"])
    p.add_argument("--barrier", choices=["paper", "ecbf"])
    p.add_argument("--duration", type=float, help="override run.duration_s")
    p.add_argument("--seed", type=int, help="override run.seed")
    p.add_argument("--control-period", type=float, help="override run.control_period_s (seconds)")
    p.add_argument("--viewer", choices=["spawn", "connect", "none"], default="none",
                   help="live Rerun viewer: spawn one, connect to URL, or none (DIR/run.rrd is always written)")
    p.add_argument("--viewer-url", default=None, help="Rerun gRPC URL for --viewer connect")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    p.add_argument("--log-level", default="WARNING")
    try:
        from .launcher import add_zenoh_arguments
    except ImportError:  # pragma: no cover - the transport is part of this package
        return p
    add_zenoh_arguments(p)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        sc = apply_overrides(load_scenario(args.scenario), args)
    except ScenarioError as exc:
        print(f"corral: {exc}", file=sys.stderr)
        return 2
    if args.transport == "zenoh":
        try:
            from .launcher import run_zenoh_cli  # provided by the multi-process transport
        except ImportError:
            print("corral: the zenoh transport is not available in this build", file=sys.stderr)
            return 2
        summary = run_zenoh_cli(sc, args)
    else:
        summary = run_inproc_cli(sc, args)
    if summary is None:
        return 1
    if not args.quiet:
        from .output import print_summary

        print_summary(summary)
    return 0
