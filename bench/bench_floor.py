"""The machine's own floor for a fixed-rate loop: a bare Python sleep loop, no corral, no bus.

    python bench/bench_floor.py [--duration 150] [--rate 50] [--rt-priority 0]

A loop sleeps to absolute deadlines ``t0 + k P`` on the monotonic clock and records how late each
wake-up is.  Whatever this loop misses, no runtime on this machine can hold: it is the operating
system's (and the hypervisor's) share of the jitter.  Prints min/median/p99/max lateness, the
fraction of periods missed (woken more than one period late) and the stalls longer than 20 ms.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from runtime.clock import set_realtime_priority  # noqa: E402


def run(duration_s: float, rate_hz: float) -> tuple[list[float], list[tuple[float, float]]]:
    """Lateness of every wake-up (s) and the stalls over 20 ms as (seconds into the run, ms)."""
    period = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    t0 = time.monotonic()
    late: list[float] = []
    stalls: list[tuple[float, float]] = []
    for k in range(1, n + 1):
        deadline = t0 + k * period
        left = deadline - time.monotonic()
        if left > 0:
            time.sleep(left)
        lateness = time.monotonic() - deadline
        late.append(lateness)
        if lateness > 0.02 and (not stalls or k * period - stalls[-1][0] > 0.5):  # one entry per stall
            stalls.append((k * period, lateness * 1e3))
    return late, stalls


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=150.0)
    p.add_argument("--rate", type=float, default=50.0, help="loop rate, Hz")
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: the normal policy)")
    args = p.parse_args(argv)
    policy = set_realtime_priority(args.rt_priority)
    console = Console()
    console.print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}, policy {policy}, "
                  f"{args.duration:g} s at {args.rate:g} Hz")
    late, stalls = run(args.duration, args.rate)
    s = sorted(late)
    n = len(s)
    missed = sum(1 for x in late if x > 1.0 / args.rate)
    t = Table(title="bare sleep loop: lateness of each wake-up")
    for col in ("periods", "min ms", "p50 ms", "p99 ms", "max ms", "missed (> 1 period late)", "stalls > 20 ms"):
        t.add_column(col, justify="right")
    t.add_row(str(n), f"{s[0] * 1e3:.3f}", f"{s[n // 2] * 1e3:.3f}", f"{s[int(n * 0.99)] * 1e3:.3f}",
              f"{s[-1] * 1e3:.1f}", f"{missed} ({100.0 * missed / n:.3f} %)", str(len(stalls)))
    console.print(t)
    for at, ms in stalls:
        console.print(f"  stall at {at:7.2f} s: {ms:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
