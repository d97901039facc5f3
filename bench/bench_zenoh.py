"""Benchmarks of the Zenoh transport against the in-process run.

1. lockstep: wall time of the paper scenario over Zenoh (every node a process)
   against ``corral run --transport inproc`` for the same duration and seed, the
   ratio, the digests, and the world's per-tick time (min / median / p99);
2. realtime at 100 Hz (``--speed 1``, control period 0.01 s): all 14 agents (10 followers, 4 leaders),
   deadline misses and loop jitter (min / median / p99 over the processes).

Usage::

    python bench/bench_zenoh.py --duration 900            # the full paper run (long)
    python bench/bench_zenoh.py --duration 60 --realtime-duration 30
    python bench/bench_zenoh.py --profile agent-5,world   # cProfile stats into DIR

Shortened runs extrapolate to 900 s with the steady per-tick rate (the start-up
of the processes is a constant, reported separately).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corral.inproc import run_inproc  # noqa: E402
from corral.launcher import LaunchConf, launch  # noqa: E402
from corral.runtime.conf import RunOptions  # noqa: E402
from wire.overrides import with_overrides  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

FULL_S = 900.0


def _scenario(path: Path, duration_s: float, control_period_s: float | None = None):
    return with_overrides(load_scenario(path), duration_s=duration_s, control_period_s=control_period_s)


def _q(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.min()), float(np.median(a)), float(np.percentile(a, 99))


@contextlib.contextmanager
def _copying_paths(enabled: bool):  # noqa: ANN202
    """The in-process reference with PathSet.at_tick returning copies (see docs/transport.md: the
    runner keeps views into a table reused every 2048 ticks); costs nothing measurable."""
    import wire.paths as core

    orig = core.PathSet.at_tick
    if enabled:
        core.PathSet.at_tick = lambda self, k: tuple(a.copy() for a in orig(self, k))  # type: ignore[method-assign]
    try:
        yield
    finally:
        core.PathSet.at_tick = orig  # type: ignore[method-assign]


def bench_lockstep(path: Path, duration_s: float, reps: int, out: Path, console: Console,
                   control_period_s: float | None = None, fix_reference: bool = True) -> dict:
    sc = _scenario(path, duration_s, control_period_s)
    n = int(round(duration_s / sc.run.control_period_s))
    rows = []
    for r in range(reps):
        t0 = time.perf_counter()
        with _copying_paths(fix_reference):
            ref = run_inproc(sc).summary
        inproc_s = time.perf_counter() - t0
        summary = launch(sc, LaunchConf(), str(path), out / f"lockstep{r}", quiet=True)
        if summary is None:
            raise SystemExit("zenoh lockstep run failed; see " + str(out / f"lockstep{r}" / "logs"))
        w = summary["processes"]["world"]["stats"]
        rows.append({"inproc_s": inproc_s, "zenoh_s": summary["wall_s"], "loop_s": w["loop_wall_s"],
                     "tick_min_us": w["tick_min_us"], "tick_p50_us": w["tick_p50_us"], "tick_p99_us": w["tick_p99_us"],
                     "digest_equal": summary["digest"] == ref["digest"], "digest": summary["digest"]})
    t = Table(title=f"lockstep, paper scenario, {duration_s:g} s simulated ({n} ticks), {reps} run(s)")
    for col in ("run", "inproc wall s", "zenoh wall s", "zenoh loop s", "ratio (loop)", "ratio (wall)",
                "tick min/p50/p99 us", "digest =="):
        t.add_column(col, justify="right")
    for i, r in enumerate(rows):
        t.add_row(str(i), f"{r['inproc_s']:.2f}", f"{r['zenoh_s']:.2f}", f"{r['loop_s']:.2f}",
                  f"{r['loop_s'] / r['inproc_s']:.2f}", f"{r['zenoh_s'] / r['inproc_s']:.2f}",
                  f"{r['tick_min_us']:.0f} / {r['tick_p50_us']:.0f} / {r['tick_p99_us']:.0f}", str(r["digest_equal"]))
    console.print(t)
    best = min(rows, key=lambda r: r["loop_s"])
    scale = FULL_S / duration_s
    extrap = {"inproc_900_s": best["inproc_s"] * scale, "zenoh_900_s": best["loop_s"] * scale
              + (best["zenoh_s"] - best["loop_s"])}
    if duration_s < FULL_S:
        console.print(f"extrapolated to 900 s: inproc {extrap['inproc_900_s']:.0f} s, zenoh "
                      f"{extrap['zenoh_900_s']:.0f} s (start-up {best['zenoh_s'] - best['loop_s']:.1f} s once), "
                      f"ratio {extrap['zenoh_900_s'] / extrap['inproc_900_s']:.2f}")
    return {"rows": rows, "extrapolated": extrap}


def bench_realtime(path: Path, duration_s: float, speed: float, out: Path, console: Console,
                   control_period_s: float | None = None) -> dict:
    sc = _scenario(path, duration_s, control_period_s)
    summary = launch(sc, LaunchConf(options=RunOptions(clock="realtime", speed=speed)), str(path), out / "realtime", quiet=True)
    if summary is None:
        raise SystemExit("zenoh realtime run failed; see " + str(out / "realtime" / "logs"))
    procs = summary["processes"]
    agents = {k: v for k, v in procs.items() if k.startswith(("agent-", "leader"))}
    t = Table(title=f"realtime x{speed:g} ({speed / sc.run.control_period_s:g} Hz loops), {duration_s:g} s simulated, "
                    f"{len(sc.follower)} followers + {len(sc.leader)} leaders (+ world)")
    for col in ("group", "deadline misses", "ticks", "jitter p99 us min / median / max", "jitter p50 us median"):
        t.add_column(col, justify="right")
    for label, group in (("followers", {k: v for k, v in agents.items() if k.startswith("agent-")}),
                         ("leaders", {k: v for k, v in agents.items() if k.startswith("leader")}),
                         ("world", {"world": procs["world"]})):
        p99 = [v["stats"].get("jitter_p99_us", 0.0) for v in group.values()]
        p50 = [v["stats"].get("jitter_p50_us", 0.0) for v in group.values()]
        misses = sum(v["counters"].get("deadline_misses", 0) for v in group.values())
        ticks = sum(v["counters"].get("ticks", 0) for v in group.values())
        lo, med, _ = _q(p99)
        t.add_row(label, str(misses), str(ticks or "-"), f"{lo:.0f} / {med:.0f} / {max(p99):.0f}",
                  f"{float(np.median(p50)):.0f}")
    console.print(t)
    d = summary["delays"]
    console.print(f"violations {summary['violations']}, min s {summary['min_s']['overall']:.4g}, stale commands "
                  f"{summary['stale_commands']}, watchdog brake ticks {procs['world']['counters'].get('watchdog_ticks')}; "
                  f"per-message delay error (experienced - configured, simulated s): tick {d['tick_err_min_s']:.4g}.."
                  f"{d['tick_err_max_s']:.4g}, wall {d['wall_err_min_s']:.4g}..{d['wall_err_max_s']:.4g}; "
                  f"messages {summary['messages']['sent']} sent / {summary['messages']['delivered']} delivered")
    return {"summary_path": str(out / "realtime" / "summary.json"), "deadline_misses": summary["deadline_misses"],
            "jitter_p99_us": {k: v["stats"].get("jitter_p99_us") for k, v in procs.items()},
            "violations": summary["violations"], "delays": d}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    p.add_argument("--duration", type=float, default=60.0, help="lockstep simulated seconds (900 = full run)")
    p.add_argument("--reps", type=int, default=1)
    p.add_argument("--realtime-duration", type=float, default=30.0)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--control-period", type=float, default=None, help="override run.control_period_s (lockstep)")
    p.add_argument("--realtime-control-period", type=float, default=0.01,
                   help="control period of the realtime run (default 0.01 s: 100 Hz)")
    p.add_argument("--skip-lockstep", action="store_true")
    p.add_argument("--raw-reference", action="store_true",
                   help="compare with the in-process run as it is (without the PathSet copy fix)")
    p.add_argument("--skip-realtime", action="store_true")
    p.add_argument("--out", default=None, help="directory for the run directories (default: a temp dir)")
    p.add_argument("--profile", default="", help="comma-separated process names to run under cProfile")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_zenoh_"))
    out.mkdir(parents=True, exist_ok=True)
    if args.profile:
        os.environ["CORRAL_PROFILE"] = args.profile
        os.environ["CORRAL_PROFILE_DIR"] = str(out)
    console = Console()
    console.print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} (other work on the machine skews "
                  f"every figure), runs in {out}")
    res: dict = {}
    if not args.skip_lockstep:
        res["lockstep"] = bench_lockstep(Path(args.scenario), args.duration, args.reps, out, console,
                                         args.control_period, fix_reference=not args.raw_reference)
    if not args.skip_realtime:
        res["realtime"] = bench_realtime(Path(args.scenario), args.realtime_duration, args.speed, out, console,
                                         args.realtime_control_period)
    if args.profile:
        import pstats

        for name in args.profile.split(","):
            for prof in sorted(out.glob(f"{name}.prof")):
                console.print(f"[bold]{prof.name}[/bold]")
                pstats.Stats(str(prof)).sort_stats("tottime").print_stats(12)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
