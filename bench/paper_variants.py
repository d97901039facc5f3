"""Reproduce the results table of docs/safety.md: every filter variant on one scenario.

    python bench/paper_variants.py [--scenario scenarios/paper.toml] [--jobs 2]
                                   [--duration S] [--out runs] [--only ob-cbf,none]

Runs ``corral run SCENARIO --transport inproc --viewer none --quiet`` once per
variant (filter and barrier), each in its own process (``--jobs`` at a time),
into ``OUT/paper-<variant>``, then ``corral compare`` on all of them (table,
``OUT/compare/compare.md`` and plots).  Wall times of runs made in parallel
share the machine: use ``--jobs 1`` when the wall time is what you measure.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

#: (directory suffix, filter, barrier) in the order of the docs' table
VARIANTS = [
    ("reference", "reference", "ecbf"),
    ("ob-cbf", "ob-cbf", "ecbf"),
    ("ob-cbf-paper", "ob-cbf", "paper"),
    ("n-cbf", "n-cbf", "ecbf"),
    ("r-cbf", "r-cbf", "ecbf"),
    ("gp-cbf", "gp-cbf", "ecbf"),
    ("apf", "apf", "ecbf"),
    ("none", "none", "ecbf"),
]


def run_variant(scenario: str, out: Path, name: str, filt: str, barrier: str, duration: float | None) -> tuple[str, int, float]:
    """One ``corral run`` in a child process; returns (name, exit status, wall seconds)."""
    cmd = [sys.executable, "-m", "corral.cli", "run", scenario, "--transport", "inproc", "--viewer", "none", "--quiet", "--uncertified",
           "--filter", filt, "--barrier", barrier, "--out", str(out / f"paper-{name}")]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    t0 = time.perf_counter()
    with open(out / f"paper-{name}.log", "w") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
    return name, rc, time.perf_counter() - t0


def main(scenario: str, out: Path, jobs: int, duration: float | None, only: set[str] | None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    todo = [v for v in VARIANTS if only is None or v[0] in only]
    failed = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_variant, scenario, out, *v, duration) for v in todo]
        for fut in futures:
            name, rc, wall = fut.result()
            print(f"{name:14s} exit {rc}  {wall:7.1f} s wall", flush=True)
            if rc != 0:
                failed.append(name)
    dirs = [str(out / f"paper-{v[0]}") for v in todo if v[0] not in failed]
    if dirs:
        subprocess.call([sys.executable, "-m", "corral.cli", "compare", *dirs, "--out", str(out / "compare")])
    return 1 if failed else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--out", type=Path, default=Path("runs"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--only", default=None, help="comma-separated variant names, e.g. ob-cbf,none")
    a = ap.parse_args()
    sys.exit(main(a.scenario, a.out, a.jobs, a.duration, set(a.only.split(",")) if a.only else None))
