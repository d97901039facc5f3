"""Cost of the reference planner on scenarios/paper.toml's geometry: environment, haven map, replans.

    nice python bench/bench_plan.py [--seconds 150] [--scenario scenarios/paper.toml] [--margin 0.5]

Builds the Environment and the HavenMap (wall times, the share of cells that are havens), then
runs one CommittedPlanner whose target is the paper's corner leader 11 (its path meets ob1 near
t = 80 s) for ``--seconds`` of scenario time at the control rate, and prints min/median/p99/max
of each replan's parts: goals, QP (update + PIQP solve), verify, and the whole replan; then the
per-tick cost (amortised) against a baseline measured in the same process, the plain
``Plan.sample`` of a tick without a replan.  Run it with ``nice`` on a shared machine; the load
average is printed with the table because other work on the two cores inflates every row.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from agent.safety.committed import CommittedPlanner
from agent.safety.environment import Environment
from agent.safety.havens import build_haven_map
from agent.safety.plan import PlanParams, verify
from wire.expr import Expr
from wire.scenario import load_scenario


def _row(name: str, xs_us: list[float]) -> str:
    a = np.asarray(xs_us)
    return (f"{name:<22} {a.size:>6} {a.min():>9.1f} {np.median(a):>9.1f} {np.percentile(a, 99):>9.1f}"
            f" {a.max():>9.1f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="scenarios/paper.toml")
    ap.add_argument("--seconds", type=float, default=150.0)
    ap.add_argument("--margin", type=float, default=0.5)
    ap.add_argument("--cell", type=float, default=0.5)
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    t0 = time.perf_counter()
    env = Environment.from_scenario(sc)
    t1 = time.perf_counter()
    hm = build_haven_map(env, margin=args.margin, cell=args.cell)
    t2 = time.perf_counter()
    print(f"environment {1e3 * (t1 - t0):.0f} ms, haven map {1e3 * (t2 - t1):.0f} ms: {hm.shape[0]} x {hm.shape[1]} "
          f"cells of {args.cell}, havens from t=0 {hm.haven_share(0.0):.3f}, ever {np.mean(hm.last < np.inf):.3f}, "
          f"never covered {np.mean(hm.last == -np.inf):.3f}")
    params = PlanParams(margin=args.margin)
    cp = CommittedPlanner(env, hm, params)
    cp.initial_plan(np.array(sc.follower[0].q0, dtype=float), 0.0)
    leader = [Expr(e) for e in sc.leader[0].position]
    parts: dict[str, list[float]] = {"goals": [], "qp (update+solve)": [], "verify": [], "replan": [], "tick": [],
                                     "tick baseline": []}
    # wrap the parts (same objects, timed around each call)
    goal_fn, solve_fn = cp.goal.goals, cp.qp.solve
    import agent.safety.committed as committed
    verify_fn = committed.verify

    def timed(fn, key):
        def inner(*a, **k):
            s = time.perf_counter()
            out = fn(*a, **k)
            parts[key].append(1e6 * (time.perf_counter() - s))
            return out
        return inner

    cp.goal.goals = timed(goal_fn, "goals")  # type: ignore[method-assign]
    cp.qp.solve = timed(solve_fn, "qp (update+solve)")  # type: ignore[method-assign]
    committed.verify = timed(verify, "verify")
    cp.replan = timed(cp.replan, "replan")  # type: ignore[method-assign]
    T = env.period_s
    for k in range(int(args.seconds / T)):
        t = k * T
        tg = np.array([e(t) for e in leader])
        tv = np.array([e.jet(t)[1] for e in leader])
        s = time.perf_counter()
        cp.step(t, tg, tv)
        parts["tick"].append(1e6 * (time.perf_counter() - s))
        s = time.perf_counter()
        cp.plan.sample(t)
        parts["tick baseline"].append(1e6 * (time.perf_counter() - s))
    committed.verify = verify_fn
    print(f"\n{args.seconds:.0f} s of scenario time, replan every {params.replan_ticks} ticks, N = {params.horizon}, "
          f"h = {params.step_ticks * T:.2f} s; commits {cp.commits}, rejections {cp.rejections}, "
          f"QP failures {cp.failures}, detours {cp.goal.detours}, solver setups {cp.qp.setups}")
    print(f"{'part (us)':<22} {'n':>6} {'min':>9} {'median':>9} {'p99':>9} {'max':>9}")
    for key, xs in parts.items():
        print(_row(key, xs))
    tick = np.asarray(parts["tick"]).mean()
    base = np.asarray(parts["tick baseline"]).mean()
    print(f"\namortised per tick: {tick:.1f} us (mean), {tick / base:.1f} x the sample-only baseline ({base:.1f} us)")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
