"""Per-follower control-step and QP-solve timings, and PIQP against Clarabel.

    python bench/bench_control.py [--duration 120] [--scenario scenarios/paper.toml]

Runs the scenario in-process once per filter variant (same process, so the
ratios between variants are meaningful on a noisy machine), prints
min/median/p99 of the full control step (observer, adaptive law, barrier rows,
QP) and of the QP solves, then re-solves every QP that needed the solver with
PIQP and with Clarabel and reports timing and the largest disagreement.
The paper reports 9 ms per step for OB-CBF and 85 ms for GP-CBF.
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import clarabel
import msgspec
import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import sparse

from corral.inproc import Swarm
from wire.scenario import load_scenario

PAPER_MS = {"ob-cbf": 9.0, "gp-cbf": 85.0}


def run_variant(path: str, filt: str, duration_s: float, barrier: str) -> tuple[np.ndarray, np.ndarray, list, float]:
    sc = load_scenario(path)
    sc = msgspec.structs.replace(
        sc,
        run=msgspec.structs.replace(sc.run, duration_s=duration_s),
        safety=msgspec.structs.replace(sc.safety, filter=filt, barrier=barrier),
    )
    swarm = Swarm(sc, record_every=10**9)
    trace: list = []
    step_ns: list[int] = []
    for c in swarm.controllers:
        if c.qp is not None:
            c.qp.trace = trace
        c.step = _timed(c.step, step_ns)  # the pure step reads no clock: the caller times it
    n = int(round(duration_s / sc.run.control_period_s))
    t0 = time.perf_counter()
    for _ in range(n):
        swarm.step()
    wall = time.perf_counter() - t0
    return np.asarray(step_ns) / 1e3, np.asarray(swarm.metrics.qp_ns.values(), dtype=float) / 1e3, trace, wall


def _timed(step: Callable, sink: list[int]) -> Callable:
    def timed(*args: object) -> object:
        t0 = time.perf_counter_ns()
        out = step(*args)
        sink.append(time.perf_counter_ns() - t0)
        return out
    return timed


def stats(us: np.ndarray) -> tuple[str, str, str]:
    if us.size == 0:
        return "-", "-", "-"
    return f"{us.min():.1f}", f"{np.median(us):.1f}", f"{np.percentile(us, 99):.1f}"


def clarabel_solve(tau_bar: np.ndarray, G: np.ndarray, h: np.ndarray, tau_max: float) -> tuple[np.ndarray | None, float]:
    d = tau_bar.size
    A = sparse.csc_matrix(np.vstack([G, np.eye(d), -np.eye(d)]))
    b = np.concatenate([h, tau_max * np.ones(d), tau_max * np.ones(d)])
    st = clarabel.DefaultSettings()
    st.verbose = False
    t0 = time.perf_counter_ns()
    solver = clarabel.DefaultSolver(sparse.csc_matrix(2.0 * np.eye(d)), -2.0 * tau_bar, A, b, [clarabel.NonnegativeConeT(b.size)], st)
    sol = solver.solve()
    dt_us = (time.perf_counter_ns() - t0) / 1e3
    return (np.array(sol.x) if str(sol.status) == "Solved" else None), dt_us


def compare_solvers(trace: list, tau_max: float, limit: int = 3000) -> tuple[np.ndarray, np.ndarray, float, int]:
    from plant.qp import SafetyQP

    if not trace:
        return np.array([]), np.array([]), 0.0, 0
    qp = SafetyQP(trace[0][1].shape[1], trace[0][1].shape[0], tau_max, 1e6)
    piqp_us, clar_us, worst, n = [], [], 0.0, 0
    for tau_bar, G, h in trace[:limit]:
        t0 = time.perf_counter_ns()
        qp.hard.update(c=-2.0 * tau_bar, G=np.asfortranarray(G), h_u=h)
        status = qp.hard.solve()
        piqp_us.append((time.perf_counter_ns() - t0) / 1e3)
        x_ref, us = clarabel_solve(tau_bar, G, h, tau_max)
        clar_us.append(us)
        if x_ref is not None and int(status) == 1:
            worst = max(worst, float(np.abs(np.array(qp.hard.result.x) - x_ref).max()))
            n += 1
    return np.asarray(piqp_us), np.asarray(clar_us), worst, n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--barrier", default="ecbf")
    ap.add_argument("--filters", default="none,n-cbf,ob-cbf,r-cbf,gp-cbf,apf")
    args = ap.parse_args()
    console = Console(width=200)
    sc = load_scenario(args.scenario)
    table = Table(title=f"control step per follower, {args.duration:g} s of {args.scenario} ({args.barrier})")
    for col in ("filter", "step min us", "step p50 us", "step p99 us", "x none (p50)", "QP calls", "QP p50 us", "QP p99 us", "paper ms/step", "run wall s"):
        table.add_column(col, justify="right")
    base = None
    traces = {}
    for filt in args.filters.split(","):
        step, qp_us, trace, wall = run_variant(args.scenario, filt, args.duration, args.barrier)
        traces[filt] = trace
        p50 = float(np.median(step))
        base = p50 if filt == "none" else base
        ratio = f"{p50 / base:.2f}" if base else "-"
        table.add_row(filt, *stats(step), ratio, str(qp_us.size), *stats(qp_us)[1:], str(PAPER_MS.get(filt, "-")), f"{wall:.1f}")
    console.print(table)
    t2 = Table(title="the same QPs (solver calls of the OB-CBF run): PIQP (dense, warm object) vs Clarabel (fresh)")
    for col in ("solver", "min us", "p50 us", "p99 us", "agreeing solutions", "max |x_piqp - x_clarabel|"):
        t2.add_column(col, justify="right")
    piqp_us, clar_us, worst, n = compare_solvers(traces.get("ob-cbf", []), sc.control.tau_max)
    t2.add_row("PIQP", *stats(piqp_us), str(n), f"{worst:.2e}")
    t2.add_row("Clarabel", *stats(clar_us), str(n), "")
    console.print(t2)


if __name__ == "__main__":
    main()
