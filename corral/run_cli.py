"""``corral run SCENARIO``: run a scenario and write its run directory."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from runtime.settings import Settings
from wire.overrides import BARRIERS, FILTERS, with_overrides
from wire.scenario import Scenario, ScenarioError, load_scenario

__all__ = ["main", "overrides_of", "open_viewer_sink"]

log = logging.getLogger("corral.run")


def overrides_of(args: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`wire.overrides.with_overrides` that the command line sets."""
    return {"duration_s": args.duration, "seed": args.seed, "control_period_s": args.control_period,
            "filter": args.filter, "barrier": args.barrier}


def refuse_uncertified(sc: Scenario, source: str, out: Path | None = None) -> str | None:
    """Why the reference filter may not run ``sc`` (one line), or None when `corral check` certifies it.

    A run the filter cannot certify stops before its first tick instead of running without the
    guarantee (``--uncertified`` runs it anyway).  With ``out`` the certificate is written to
    ``out/certificate.json`` either way."""
    import json

    from agent.safety.certificate import certify_scenario

    cert = certify_scenario(sc)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "certificate.json").write_text(json.dumps(cert.as_dict(), indent=2, default=float))
    if cert.verdict == "valid":
        return None
    return f"{source}: not certified ({cert.verdict}): {cert.reason}; `corral check {source}` explains, --uncertified runs it anyway"


def run_inproc_cli(sc: Scenario, args: argparse.Namespace, env: Settings) -> dict:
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

        sink = open_viewer_sink(sc, args, env)
        try:
            result = run_inproc(sc, progress=progress, on_frame=sink.frame)
        finally:
            sink.close()
    write_run(Path(args.out), result.summary, result.series, Path(args.scenario))
    return result.summary


def open_viewer_sink(sc: Scenario, args: argparse.Namespace, env: Settings):  # -> CompositeSink
    """The Rerun/MCAP sink for this run (always saves DIR/run.rrd; --viewer spawn|connect URL|none), in a
    process of its own (:class:`corral.viz.ProcessSink`: the loop pays a pickle per frame, not GIL hand-offs)."""
    from .viz import open_sink

    return open_sink(sc, Path(args.out), args.viewer, args.viewer_url, recording_id=env.recording_id,
                     child_process=True)


def build_parser() -> argparse.ArgumentParser:
    from .launcher import add_zenoh_arguments

    p = argparse.ArgumentParser(prog="corral run", description="Run a scenario and write DIR/summary.json.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", default="runs/latest", help="run directory (default: runs/latest)")
    p.add_argument("--transport", choices=["inproc", "zenoh"], default="zenoh",
                   help="zenoh: every node its own process on 127.0.0.1 (default); inproc: one process")
    p.add_argument("--filter", choices=FILTERS)
    p.add_argument("--barrier", choices=BARRIERS)
    p.add_argument("--duration", type=float, help="override run.duration_s")
    p.add_argument("--seed", type=int, help="override run.seed")
    p.add_argument("--control-period", type=float, help="override run.control_period_s (seconds)")
    p.add_argument("--viewer", choices=["spawn", "connect", "none"], default="none",
                   help="live Rerun viewer: spawn one, connect to URL, or none (DIR/run.rrd is always written)")
    p.add_argument("--viewer-url", default=None, help="Rerun gRPC URL for --viewer connect")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    p.add_argument("--log-level", default="WARNING")
    p.add_argument("--uncertified", action="store_true",
                   help="run the reference filter even when `corral check` cannot certify the scenario")
    add_zenoh_arguments(p)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        env = Settings.from_env(os.environ)
        sc = with_overrides(load_scenario(args.scenario), **overrides_of(args))
    except (ScenarioError, ValueError) as exc:
        print(f"corral: {exc}", file=sys.stderr)
        return 2
    if sc.safety.filter == "reference":
        refusal = refuse_uncertified(sc, args.scenario, Path(args.out))
        if refusal and args.uncertified:
            log.warning("running uncertified: %s", refusal)
        elif refusal:
            print(f"corral: {refusal}", file=sys.stderr)
            return 2
    if args.transport == "zenoh":
        from .launcher import run_zenoh_cli

        summary = run_zenoh_cli(sc, args, env)
    else:
        summary = run_inproc_cli(sc, args, env)
    if summary is None:
        return 1
    if not args.quiet:
        from .output import print_summary

        print_summary(summary)
    return 0
