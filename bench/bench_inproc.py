"""The in-process tick with the d = 2 fast paths against the reference paths, in one process.

    python bench/bench_inproc.py [--duration 60] [--rounds 3] [--scenario scenarios/paper.toml]

Runs the scenario's first ``--duration`` seconds in-process (no sinks) ``--rounds`` times
with the reference paths (``FollowerController._law2 = None``, ``ObCbfFilter.fast = False``:
the numpy code every d runs) and with the fast paths (the default), alternating, so that
both see the same machine load.  Prints per-tick wall time min / median / p99 (all ticks
of all rounds), the total wall and CPU time per variant, and the ratios fast / reference.
The two variants agree to rounding (``tests/unit/agent/law/test_control_fast.py``); the table
also prints each variant's digest and filter modes.
"""

from __future__ import annotations

import argparse
import os
import time

import msgspec
import numpy as np
from rich.console import Console
from rich.table import Table

from corral.inproc import Swarm
from wire.scenario import load_scenario


def run(path: str, duration_s: float, fast: bool) -> tuple[np.ndarray, float, float, str, dict]:
    sc = load_scenario(path)
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=duration_s))
    swarm = Swarm(sc, record_every=10)
    if not fast:
        for c in swarm.controllers:
            c._law2 = None
            if hasattr(c.filter, "fast"):
                c.filter.fast = False  # type: ignore[attr-defined]
    n = int(round(duration_s / sc.run.control_period_s))
    tick_ns = np.empty(n, dtype=np.int64)
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(n):
        t0 = time.perf_counter_ns()
        swarm.step()
        tick_ns[k] = time.perf_counter_ns() - t0
    return tick_ns / 1e3, time.perf_counter() - w0, time.process_time() - c0, swarm.digest(), dict(swarm.metrics.modes)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    res: dict[str, dict] = {v: {"us": [], "wall": 0.0, "cpu": 0.0} for v in ("reference", "fast")}
    for _ in range(args.rounds):
        for name in ("reference", "fast"):
            us, wall, cpu, digest, modes = run(args.scenario, args.duration, name == "fast")
            r = res[name]
            r["us"].append(us)
            r["wall"] += wall
            r["cpu"] += cpu
            r["digest"], r["modes"] = digest, modes
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    table = Table(title=f"in-process tick (10 followers + world), {args.duration:g} s of {args.scenario} x {args.rounds} "
                        f"rounds, load average {load}")
    for col in ("paths", "tick min us", "tick p50 us", "tick p99 us", "wall s", "cpu s", "p50 ratio", "cpu ratio",
                "digest", "modes"):
        table.add_column(col, justify="right")
    base = res["reference"]
    base_us = np.concatenate(base["us"])
    for name, r in res.items():
        us = np.concatenate(r["us"])
        table.add_row(name, f"{us.min():.0f}", f"{np.median(us):.0f}", f"{np.percentile(us, 99):.0f}", f"{r['wall']:.1f}",
                      f"{r['cpu']:.1f}", f"{np.median(us) / np.median(base_us):.2f}", f"{r['cpu'] / base['cpu']:.2f}",
                      r["digest"][:12], " ".join(f"{k}={v}" for k, v in sorted(r["modes"].items())))
    Console(width=220).print(table)


if __name__ == "__main__":
    main()
