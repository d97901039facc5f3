"""The tracking law's cost per call: the numpy reference against the d = 2 float path.

    python bench/bench_tracking.py [--calls 20000]

Both run in this process on the same inputs (planar2, Section V's box); prints min / median /
p99 in microseconds per call and the ratio of the medians.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agent.law.tracking import TrackingGains, mhat2, tracking_step, tracking_step2
from plant.models import Planar2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    n = ap.parse_args().calls
    model, box = Planar2(), np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
    tc, g = box.mean(axis=1), TrackingGains(10.0, 2.0)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(n, 10))
    th = box.mean(axis=1)
    mh, bx = mhat2(model, tc), (box[:, 0].tolist(), box[:, 1].tolist())
    ref, fast = np.empty(n), np.empty(n)
    for i in range(n):
        v = xs[i]
        t0 = time.perf_counter_ns()
        tracking_step(model, v[0:2], v[2:4], v[4:6], v[6:8], v[8:10], th, tc, box, g, 0.02)
        t1 = time.perf_counter_ns()
        ref[i] = t1 - t0
        vl = v.tolist()
        t0 = time.perf_counter_ns()
        tracking_step2(model, vl[0:2], vl[2:4], vl[4:6], vl[6:8], vl[8:10], th.tolist(), mh, bx, g, 0.02)
        t1 = time.perf_counter_ns()
        fast[i] = t1 - t0
    print(f"{'path':10s} {'min us':>8s} {'median us':>10s} {'p99 us':>8s}")
    for name, a in (("numpy", ref), ("float d=2", fast)):
        print(f"{name:10s} {a.min() / 1e3:8.2f} {np.median(a) / 1e3:10.2f} {np.percentile(a, 99) / 1e3:8.2f}")
    print(f"median ratio numpy / float: {np.median(ref) / np.median(fast):.1f}")


if __name__ == "__main__":
    main()
