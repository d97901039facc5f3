"""Benchmarks of the Zenoh transport against the in-process run: one table, one row per configuration.

Rows (``--rows``, comma-separated; default all):

* ``lockstep-router`` / ``lockstep-peer``: the paper scenario in lockstep over Zenoh (every node
  a process; nodes clients of one router, or a mesh of peers) against the in-process run of
  the same duration and seed in this process: wall and loop ratio, digests equal;
* ``rt50-spread`` / ``rt50-tick`` / ``rt100-spread``: realtime at 50 or 100 Hz (speed 1), followers
  in their own slots of the period (``--agent-phase spread``) or all waking on the tick;
* ``rt50-secure``: 50 Hz with mutual TLS and the router's access control (``--secure``);
* ``rt50-fifo`` / ``rt100-fifo``: with ``--rt-priority 10`` (SCHED_FIFO when allowed; not by default);
* ``scaleN`` (only when named): a generated scenario (seed 1) with N followers, 50 Hz, one
  process per follower -- where the 2 cores run out; ``scaleNxK``: K followers per process
  (``--agents-per-process K``).

Columns: wall ratio (lockstep: Zenoh loop / in-process), CPU per tick of the world and of the
median follower (every thread of the process, from tick 0 on), voluntary context switches
(wake-ups) per follower tick, deadline misses, follower loop jitter p50 / p99 / max, watchdog
brake ticks, violations.

Usage::

    python bench/bench_zenoh.py                                   # 30 s lockstep, 30 s realtime rows
    python bench/bench_zenoh.py --duration 900 --rows lockstep-router
    python bench/bench_zenoh.py --profile agent-5,world           # cProfile stats into DIR

The machine's load average is printed first: other work on the machine skews every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_bus_floor import figures as floor_figures  # noqa: E402
from corral.generate_cli import write_generated  # noqa: E402
from corral.inproc import run_inproc  # noqa: E402
from corral.launcher import LaunchConf, launch  # noqa: E402
from runtime.conf import RunOptions  # noqa: E402
from wire.overrides import with_overrides  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402


@dataclass(frozen=True)
class Row:
    """One configuration of the table."""

    clock: str
    period_s: float | None  # None: the scenario's control period
    bus: str = "router"
    phase: str = "spread"
    secure: bool = False
    rt_priority: int = 0
    followers: int = 0  # > 0: a generated scenario (seed 1) with this many followers instead of --scenario
    per_process: int = 1  # followers hosted per agent process (--agents-per-process)


ROWS = {
    "lockstep-router": Row("lockstep", None),
    "lockstep-peer": Row("lockstep", None, bus="peer"),
    "rt50-spread": Row("realtime", 0.02),
    "rt50-tick": Row("realtime", 0.02, phase="tick"),
    "rt50-secure": Row("realtime", 0.02, secure=True),
    "rt50-fifo": Row("realtime", 0.02, rt_priority=10),
    "rt100-spread": Row("realtime", 0.01),
    "rt100-fifo": Row("realtime", 0.01, rt_priority=10),
}
#: rows run unless --rows says otherwise (``scaleN`` rows -- N followers of a generated scenario at 50 Hz,
#: e.g. ``scale50`` -- are only run when named)
DEFAULT_ROWS = ["lockstep-router", "lockstep-peer", "rt50-spread", "rt50-tick", "rt50-secure", "rt100-spread"]


def row_spec(name: str) -> Row:
    """The configuration of a row name (``scaleN``: N followers, realtime 50 Hz, SCHED_FIFO off;
    ``scaleNxK``: the same with K followers per agent process)."""
    if name in ROWS:
        return ROWS[name]
    n, _, k = name[5:].partition("x")
    if name.startswith("scale") and n.isdigit() and int(n) > 0 and (not k or (k.isdigit() and int(k) > 0)):
        return Row("realtime", 0.02, followers=int(n), per_process=int(k or 1))
    raise KeyError(name)


def _per_tick(stats: dict, key: str, ticks: int) -> float:
    return stats.get(key, 0.0) / max(ticks, 1)


def measure(name: str, path: Path, duration_s: float, out: Path, inproc_cache: dict, floor: bool = True) -> dict:
    """One configuration: run it (after the bus's floor of the same configuration), return its row."""
    spec = row_spec(name)
    clock, period = spec.clock, spec.period_s
    if spec.followers:
        path = write_generated(1, out / f"{name}.toml", duration_s, spec.followers)
    sc = with_overrides(load_scenario(path), duration_s=duration_s, control_period_s=period)
    n = round(duration_s / sc.run.control_period_s)
    row: dict = {"row": name, "ticks": n, "followers": len(sc.follower)}
    if clock == "lockstep":
        key = (duration_s, period)
        if key not in inproc_cache:
            t0 = time.perf_counter()
            inproc_cache[key] = (run_inproc(sc).summary, time.perf_counter() - t0)
        ref, inproc_s = inproc_cache[key]
    if floor:  # the bus's own floor for the same scenario, duration and rate, just before (an A/B pair)
        row["load_floor"] = os.getloadavg()[0]  # the graph of ``path``, the rate and duration of this row
        row["floor"] = floor_figures(str(path), duration_s, 1.0 / sc.run.control_period_s, clock)
    conf = LaunchConf(options=RunOptions(clock=clock, agent_phase=spec.phase, rt_priority=spec.rt_priority),
                      bus=spec.bus, secure=spec.secure, agents_per_process=spec.per_process)
    row["load"] = os.getloadavg()[0]
    summary = launch(sc, conf, str(path), out / name, quiet=True)
    if summary is None:
        summary_path = out / name / "summary.json"  # a failed run still writes its summary
        if not summary_path.is_file():
            row["failed"] = f"no summary; see {out / name / 'logs'}"
            return row
        summary = json.loads(summary_path.read_text())
    return fill_row(row, summary, clock, n, inproc_s if clock == "lockstep" else 0.0,
                    ref if clock == "lockstep" else None)


def fill_row(row: dict, summary: dict, clock: str, n: int, inproc_s: float, ref: dict | None) -> dict:
    """The row's figures from a run's ``summary.json`` (``failed`` holds the reason of a failed run)."""
    if summary.get("status") not in (None, "ok"):
        row["failed"] = str(summary.get("failure") or summary.get("status"))
    procs = summary["processes"]
    world = procs["world"]
    followers = [p for k, p in procs.items() if k.startswith("agent-")]
    row["world_cpu_ms"] = 1e3 * _per_tick(world["stats"], "loop_cpu_s", n)
    # a process hosting K followers reports its own figures with each of them: per follower, divide by K
    share = [max(p["stats"].get("agents_in_process", 1.0), 1.0) for p in followers]
    row["agent_cpu_ms"] = float(np.median([1e3 * _per_tick(p["stats"], "loop_cpu_s", n) / k
                                           for p, k in zip(followers, share)]))
    row["agent_wakeups"] = float(np.median([_per_tick(p["stats"], "loop_ctx_voluntary", n) / k
                                            for p, k in zip(followers, share)]))
    row["violations"] = summary["violations"]
    row["watchdog"] = world["counters"].get("watchdog_ticks", 0)
    if clock == "lockstep" and ref is not None:
        row["ratio_loop"] = world["stats"]["loop_wall_s"] / inproc_s
        row["ratio_wall"] = summary["wall_s"] / inproc_s
        row["inproc_s"], row["zenoh_loop_s"] = inproc_s, world["stats"]["loop_wall_s"]
        row["digest_equal"] = summary["digest"] == ref["digest"]
    else:
        steps = sum(p["counters"].get("ticks", 0) for p in followers)
        misses = sum(p["counters"].get("deadline_misses", 0) for p in followers)
        # of the follower-ticks scheduled (a follower that falls behind skips ticks: each skipped one is a miss)
        row["misses_pct"] = 100.0 * misses / max(n * len(followers), 1)
        row["steps"] = steps
        p50 = [p["stats"].get("jitter_p50_us", 0.0) / 1e3 for p in followers]
        p99 = [p["stats"].get("jitter_p99_us", 0.0) / 1e3 for p in followers]
        mx = [p["stats"].get("jitter_max_us", 0.0) / 1e3 for p in followers]
        row["jitter_ms"] = (float(np.median(p50)), float(np.median(p99)), float(max(mx)))
    return row


def _ratio(a: float | None, b: float | None) -> str:
    return f"{a / b:.2f}" if a and b else "-"


def table(rows: list[dict], duration_s: float) -> Table:
    """One table: each corral row with the bus's floor of the same configuration beside it (same run)."""
    t = Table(title=f"Zenoh transport, {duration_s:g} s simulated per row; 'floor': bench_bus_floor.py, the same "
              "messages with no corral work, run just before each row")
    for col in ("row", "followers", "load", "ratio loop (wall)", "lockstep wall s (floor)", "wall / floor",
                "world cpu/tick ms (floor)", "follower cpu/tick ms (floor)", "follower / floor",
                "wake-ups/follower tick", "misses % (floor)", "jitter p50 / p99 / max ms", "watchdog", "violations",
                "digest =="):
        t.add_column(col, justify="right")
    for r in rows:
        fl = r.get("floor") or {}
        fl = {} if "failed" in fl else fl
        if "world_cpu_ms" not in r:
            t.add_row(r["row"], str(r.get("followers", "-")), f"{r.get('load', 0):.1f}",
                      f"failed: {r.get('failed', '?')}", "-", "-", "-",
                      f"- ({fl.get('follower_cpu_ms', 0):.3f})" if fl else "-", *["-"] * 7)
            continue
        lock = "ratio_loop" in r
        wall = f"{r['zenoh_loop_s']:.1f} ({fl['wall_s']:.1f})" if lock and fl.get("wall_s") else "-"
        t.add_row(r["row"], str(r["followers"]), f"{r.get('load_floor', 0):.1f}/{r.get('load', 0):.1f}",
                  f"{r['ratio_loop']:.2f} ({r['ratio_wall']:.2f})" if lock else "-",
                  wall, _ratio(r.get("zenoh_loop_s"), fl.get("wall_s")) if lock else "-",
                  f"{r['world_cpu_ms']:.2f} ({fl['world_cpu_ms']:.2f})" if fl else f"{r['world_cpu_ms']:.2f}",
                  f"{r['agent_cpu_ms']:.3f} ({fl['follower_cpu_ms']:.3f})" if fl else f"{r['agent_cpu_ms']:.3f}",
                  _ratio(r["agent_cpu_ms"], fl.get("follower_cpu_ms")), f"{r['agent_wakeups']:.1f}",
                  "-" if lock else f"{r['misses_pct']:.3f}" + (f" ({fl['missed_pct']:.3f})" if fl else ""),
                  "-" if lock else " / ".join(f"{x:.2f}" for x in r["jitter_ms"]), str(r["watchdog"]),
                  str(r["violations"]), str(r.get("digest_equal", "-")) + (" (failed)" if "failed" in r else ""))
    return t


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per row")
    p.add_argument("--rows", default=",".join(DEFAULT_ROWS),
                   help=f"comma-separated, of: {', '.join(ROWS)}, scaleN (default: {','.join(DEFAULT_ROWS)})")
    p.add_argument("--out", default=None, help="directory for the run directories (default: a temp dir)")
    p.add_argument("--profile", default="", help="comma-separated process names to run under cProfile")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--no-floor", action="store_true", help="do not run the bus's floor beside each row")
    args = p.parse_args(argv)
    names = [x for x in args.rows.split(",") if x]
    unknown = []
    for x in names:
        try:
            row_spec(x)
        except KeyError:
            unknown.append(x)
    if unknown:
        p.error(f"unknown row(s): {', '.join(unknown)}")
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_zenoh_"))
    out.mkdir(parents=True, exist_ok=True)
    if args.profile:  # read by the nodes' Settings at their start-up
        os.environ["CORRAL_PROFILE"] = args.profile
        os.environ["CORRAL_PROFILE_DIR"] = str(out)
    console = Console(width=max(200, Console().width))  # one row per line when piped to a file
    console.print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} (other work on the machine skews "
                  f"every figure), runs in {out}")
    cache: dict = {}
    rows = []
    for name in names:
        rows.append(measure(name, Path(args.scenario), args.duration, out, cache, floor=not args.no_floor))
        console.print(f"{name} done (load {os.getloadavg()[0]:.2f})")
    console.print(table(rows, args.duration))
    if args.profile:
        import pstats

        for name in args.profile.split(","):
            for prof in sorted(out.rglob(f"{name}.prof")):
                console.print(f"[bold]{prof}[/bold]")
                pstats.Stats(str(prof)).sort_stats("tottime").print_stats(12)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
