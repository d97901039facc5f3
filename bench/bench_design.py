"""Solve time and LMI size of the delay certificate for 10, 20, 40 followers.

Random connected graphs: every follower receives from a leader or from an
earlier follower (so Assumption 1 holds) plus a few random follower links;
each edge is put in one of X delay classes at random.  For each size the
table gives the LMI order and variable count (rank-reduced and, for
comparison, unreduced), the time of the first solve (cvxpy compilation +
Clarabel) and of a re-solve with new parameters (min / median over repeats),
and the wall time of the bisection for c* = largest certified k*phi.

Run: ``.venv/bin/python bench/bench_design.py [--repeats 3] [--sizes 10 20 40]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

from corral.design.lmi import _CACHE, certify, factor_classes, lmi_size
from corral.design.search import max_product


def random_classes(m: int, n_leaders: int, X: int, extra: int, seed: int) -> list[np.ndarray]:
    """Class Laplacians L_{1,a} of a random graph with a leader path to every follower."""
    rng = np.random.default_rng(seed)
    edges: set[tuple[int, int]] = set()  # (src, dst); src < 0 is a leader
    for i in range(m):
        src = -1 - int(rng.integers(n_leaders)) if i == 0 or rng.random() < 0.3 else int(rng.integers(i))
        edges.add((src, i))
    while len(edges) < m + extra:
        a, b = (int(x) for x in rng.integers(m, size=2))
        if a != b:
            edges.add((a, b))
    Ls = [np.zeros((m, m)) for _ in range(X)]
    for src, dst in sorted(edges):
        L = Ls[int(rng.integers(X))]
        L[dst, dst] += 1.0
        if src >= 0:
            L[dst, src] -= 1.0
    return [L for L in Ls if np.any(L)]


def conservatism(rtol: float = 1e-2) -> None:
    """Certified k*phi of scenarios/paper.toml vs where the spectrum / the simulation go unstable."""
    from corral.design.delays import delay_bounds
    from corral.design.simulate import delay_grid, simulate_delayed
    from corral.design.spectral import rightmost_root
    from netem.schedule import DelaySchedule
    from plant.graph import build_graph
    from wire.expr import Expr
    from wire.scenario import load_scenario

    sc = load_scenario("scenarios/paper.toml")
    g = build_graph(sc)
    b = delay_bounds(sc)
    A = [-L for L in g.L1_classes]
    out = {}
    for name, gam in (("gamma = %.3f" % b.gamma, b.gamma), ("constant (gamma = 0)", 0.0), ("rate-free", None)):
        c, n, _ = max_product(g.L1_classes, gam, rtol=rtol)
        out[name] = c
        print(f"certified c* ({name}): {c:.4f}  -> max_phi for k = 0.86: {c / 0.86:.4f} s", flush=True)

    def bisect(unstable, lo: float, hi: float) -> float:
        while hi - lo > 1e-3 * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
        return 0.5 * (lo + hi)

    c_uni = bisect(lambda c: rightmost_root(A, [c] * len(A), N=20).real > 0, 0.0, 2.0)
    print(f"spectral boundary, all delays equal and constant: k*T = {c_uni:.4f}", flush=True)
    phis = np.array([cb.phi for cb in b.classes]) / b.phi
    c_frozen = bisect(lambda c: rightmost_root(A, list(c * phis), N=20).real > 0, 0.0, 3.0)
    print(f"spectral boundary, delays frozen at their class maxima sup T_a: k*phi = {c_frozen:.4f}", flush=True)
    scheds = [DelaySchedule(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.seed, i) for i, dc in enumerate(sc.delay_class)]
    dt, t_end = 0.005, 120.0
    delays = delay_grid(scheds, t_end, dt)
    x0 = np.random.default_rng(5).standard_normal((g.m, 1))
    k_sim = bisect(lambda k: simulate_delayed(g.L1_classes, k, delays, dt, x0).growth(0.1) > 1.0, 0.1, 6.0)
    print(f"simulation of the scenario's time-varying delays diverges from k = {k_sim:.4f} "
          f"(k*phi = {k_sim * b.phi:.4f})", flush=True)
    c = out["gamma = %.3f" % b.gamma]
    print(f"conservatism: c*/c_sim = {c / (k_sim * b.phi):.3f}, c*/c_frozen = {c / c_frozen:.3f}, "
          f"c*/c_uniform = {c / c_uni:.3f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--conservatism", action="store_true", help="paper scenario: certified vs actual boundary")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--classes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--gamma", type=float, default=0.3)
    ap.add_argument("--solver", default="CLARABEL", choices=["CLARABEL", "SCS"])
    ap.add_argument("--no-bisection", action="store_true")
    ap.add_argument("--bisect-max", type=int, default=20, help="bisection for c* only up to this many followers")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if args.conservatism:
        conservatism()
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"corral design certificate: {args.classes} delay classes, gamma = {args.gamma}, {args.solver}")
    for col in ("m", "classes", "LMI order", "vars", "unreduced order/vars", "first solve wall/cpu [s]",
                "re-solve wall min/med, cpu min [s]", "c*", "bisection [s] (solves)"):
        t.add_column(col, justify="right")
    for m in args.sizes:
        Ls = random_classes(m, 4, args.classes, extra=m, seed=m)
        L1 = sum(Ls)
        assert abs(np.linalg.det(L1)) > 1e-9
        mu = np.linalg.eigvals(L1)
        c_ref = 0.5 * float(min((np.pi / 2 - abs(np.angle(z))) / abs(z) for z in mu))
        ranks = [U.shape[1] for U, _ in factor_classes(Ls)]
        size = lmi_size(m, ranks)
        full = lmi_size(m, [m] * len(Ls))
        _CACHE.clear()
        print(f"m={m}: {len(Ls)} classes, ranks {ranks}", flush=True)
        t0, p0 = time.perf_counter(), time.process_time()
        first = certify(Ls, c_ref, args.gamma, solver=args.solver)
        t_first, p_first = time.perf_counter() - t0, time.process_time() - p0
        times, cpus = [], []
        for r in range(args.repeats):
            t0, p0 = time.perf_counter(), time.process_time()
            certify(Ls, c_ref * (0.9 + 0.05 * r), args.gamma, solver=args.solver)
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - p0)
        if args.no_bisection or m > args.bisect_max:
            c_star, bis, n = float("nan"), float("nan"), 0
        else:
            t0 = time.perf_counter()
            c_star, n, _ = max_product(Ls, args.gamma, rtol=1e-2, solver=args.solver)
            bis = time.perf_counter() - t0
        print(f"m={m}: order {size['lmi_dim']}, first {t_first:.2f} s, re-solve {min(times):.2f} s (cpu {min(cpus):.2f} s), "
              f"c* {c_star:.4f} in {bis:.1f} s", flush=True)
        t.add_row(
            str(m), str(len(Ls)), str(size["lmi_dim"]), str(size["n_vars"]), f"{full['lmi_dim']}/{full['n_vars']}",
            f"{t_first:.2f} / {p_first:.2f}" + ("" if first.feasible else " (infeasible)"),
            f"{min(times):.2f} / {statistics.median(times):.2f} / {min(cpus):.2f}", f"{c_star:.4f}", f"{bis:.1f} ({n})",
        )
    Console(width=200).print(t)


if __name__ == "__main__":
    main()
