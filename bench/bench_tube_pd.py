"""The PD tube certificate: rho per case and the cost of certify / choose_gains.

    python bench/bench_tube_pd.py [--repeat 5]

For Section V's box, a +-20 % and a +-5 % box around the Section V arm (1.3, 0.06, 0.3) and a
pointmass box (m = 1 +- 50 %, a constant force in [-0.5, 0.5]^2), T = 0.01, 0.02, 0.05 and
(v_max, a_max) = (0.5, 0.5), (1, 1), (1, 2), tau_max = 60: the gains choose_gains_pd picks, the
certified rho (inf: the bound does not converge), the torque demand and the dominant term.  Then
certify_tube_pd and choose_gains_pd timed (min / median / p99 over --repeat runs; choose_gains_pd
with a cold cache of the mode check, as at a run's start) against certify_tube of agent.safety.tube
on the same case, in this process.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from agent.safety import tube_pd
from agent.safety.tube import ReferenceLimits, TrackingGains, certify_tube
from agent.safety.tube_pd import certify_tube_pd, choose_gains_pd
from plant.models import Planar2, PointMass

ARM = np.array([1.3, 0.06, 0.3])
CASES = (("paper", Planar2(), np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])),
         ("arm+-20%", Planar2(), np.stack([ARM * 0.8, ARM * 1.2], axis=1)),
         ("arm+-5%", Planar2(), np.stack([ARM * 0.95, ARM * 1.05], axis=1)),
         ("pointmass", PointMass(), np.array([[0.5, 1.5], [-0.5, 0.5], [-0.5, 0.5]])))
TERMS = ("disturbance", "hold", "coriolis", "dH", "metric", "zoh_deviation")


def _stats(xs: list[float]) -> str:
    xs = sorted(xs)
    return f"{1e3 * xs[0]:8.1f} {1e3 * xs[len(xs) // 2]:8.1f} {1e3 * xs[min(len(xs) - 1, int(0.99 * len(xs)))]:8.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"{'box':10s} {'T':>5s} {'v':>4s} {'a':>4s} {'k_d':>7s} {'lam':>6s} {'rho':>9s} {'tau_d':>7s}  dominant")
    for name, model, box in CASES:
        for T in (0.01, 0.02, 0.05):
            for v, a in ((0.5, 0.5), (1.0, 1.0), (1.0, 2.0)):
                lim = ReferenceLimits(v, a)
                g = choose_gains_pd(model, box, T, lim, 60.0)
                c = certify_tube_pd(model, box, box.mean(axis=1), g, lim, T, 60.0)
                terms = dict(c.terms)
                dom = max((k for k in TERMS if k in terms), key=lambda k: terms[k], default="-")
                rho = f"{c.rho:9.4f}" if math.isfinite(c.rho) else "      inf"
                flag = "" if c.ok else "  (" + c.reasons[0][:40] + ")"
                print(f"{name:10s} {T:5.2f} {v:4.1f} {a:4.1f} {g.k:7.2f} {g.lam:6.2f} {rho} {c.tau_demand:7.3g}  {dom}{flag}")
    model, box = CASES[1][1], CASES[1][2]
    lim, T = ReferenceLimits(1.0, 1.0), 0.02
    g = TrackingGains(47.2, 17.8)
    cert_pd, choose, cert_old = [], [], []
    for _ in range(args.repeat):
        tube_pd.mode_rate.cache_clear()
        t0 = time.perf_counter()
        certify_tube_pd(model, box, box.mean(axis=1), g, lim, T, 60.0)
        cert_pd.append(time.perf_counter() - t0)
        tube_pd.mode_rate.cache_clear()
        t0 = time.perf_counter()
        choose_gains_pd(model, box, T, lim, 60.0)
        choose.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        certify_tube(model, box, box.mean(axis=1), TrackingGains(20.0, 1.0), lim, T, 60.0)
        cert_old.append(time.perf_counter() - t0)
    print(f"\n{'ms (arm+-20%, T = 0.02)':28s} {'min':>8s} {'median':>8s} {'p99':>8s}")
    print(f"{'certify_tube_pd (cold)':28s} {_stats(cert_pd)}")
    print(f"{'choose_gains_pd (cold)':28s} {_stats(choose)}")
    print(f"{'certify_tube (baseline)':28s} {_stats(cert_old)}")


if __name__ == "__main__":
    main()
