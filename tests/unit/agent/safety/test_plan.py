"""The plan: exact sampling, the QP against a second solver, bounds, and verify against brute force."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest

from agent.safety.plan import OCT, Plan, PlanParams, PlanQP, rest_plan, verify

from conftest import MARGIN


def _random_plan(rng: np.random.Generator, n: int = 6) -> Plan:
    return Plan(0.4, 0.1, rng.normal(size=2), rng.normal(size=2), rng.normal(size=(n, 2)))


def test_sample_is_the_exact_double_integrator() -> None:
    plan = _random_plan(np.random.default_rng(0))
    ts = np.linspace(plan.t0, plan.t_end - 1e-6, 301)
    eps = 1e-6
    for t in ts[1:-1]:
        r, dr, ddr = plan.sample(t)
        rp, drp, _ = plan.sample(t + eps)
        rm, drm, _ = plan.sample(t - eps)
        assert np.allclose((rp - rm) / (2 * eps), dr, atol=1e-5)
        k = int((t - plan.t0) // plan.h)
        if abs(t - (plan.t0 + k * plan.h)) > 2 * eps and abs(t - (plan.t0 + (k + 1) * plan.h)) > 2 * eps:
            assert np.allclose((drp - drm) / (2 * eps), ddr, atol=1e-5)
    # the knots are the sample's values (continuity), sample_many agrees with sample
    r, v = plan.knots()
    for k in range(plan.n):
        assert np.allclose(plan.sample(plan.t0 + k * plan.h)[0], r[k], atol=1e-12)
    pos, vel = plan.sample_many(ts)
    assert np.allclose(pos, np.array([plan.sample(t)[0] for t in ts]), atol=1e-12)
    # after the end: at rest at the terminal point
    r_end, dr_end, ddr_end = plan.sample(plan.t_end + 3.0)
    assert np.allclose(r_end, r[-1]) and not dr_end.any() and not ddr_end.any()


def _solve_case(env, params, r0, v0, t0, goal, havens):
    qp = PlanQP(env, params)
    N = params.horizon
    # the terminal cell: within a unit of r0 toward the goal (reachable in the horizon)
    u = goal - r0
    aim = r0 + u * min(1.0, 1.0 / np.linalg.norm(u))
    cell = havens.nearest_haven(aim, t0 + N * qp.h, radius=3.0)
    lo, hi = havens.cell_box(*cell, shrink=1e-6)
    prev = np.tile(r0, (N, 1))
    sol = qp.solve(r0, v0, t0, np.tile(goal, (N, 1)), prev, lo, hi)
    return qp, sol


def test_qp_matches_clarabel(paper_env, paper_havens, params) -> None:
    # near ob1 with a goal behind it: disc rows bind
    r0, v0, t0 = np.array([19.5, 73.5]), np.array([0.3, 0.2]), 10.0
    qp, sol = _solve_case(paper_env, params, r0, v0, t0, np.array([18.5, 75.0]), paper_havens)
    assert sol.status == "solved" and sol.rows >= 1
    d = qp.problem()
    x = cp.Variable(qp.nv)
    P = d["P"].toarray()
    G = d["G"].toarray()
    lo_ok = np.isfinite(d["h_l"])
    hi_ok = np.isfinite(d["h_u"])
    cons = [d["A"].toarray() @ x == d["b"], G[lo_ok] @ x >= d["h_l"][lo_ok], G[hi_ok] @ x <= d["h_u"][hi_ok]]
    fin = np.isfinite(d["x_l"])
    cons += [x[fin] >= d["x_l"][fin], x[fin] <= d["x_u"][fin]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, P) + d["c"] @ x), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal"
    # the same optimum (the problem is flat along saturated accelerations: compare costs, and
    # the PIQP point's feasibility in the other formulation)
    xp = np.array(qp.solver.result.x)
    cost = lambda z: 0.5 * z @ P @ z + d["c"] @ z  # noqa: E731
    assert cost(xp) == pytest.approx(cost(x.value), rel=1e-7, abs=1e-7)
    assert np.abs(d["A"] @ xp - d["b"]).max() < 1e-7
    assert (G[lo_ok] @ xp - d["h_l"][lo_ok]).min() > -1e-7
    assert (d["h_u"][hi_ok] - G[hi_ok] @ xp).min() > -1e-7
    assert np.abs(sol.plan.knots()[0][-1] - x.value[-4:-2]).max() < 1e-3


def test_solution_respects_the_bounds(paper_env, paper_havens, params) -> None:
    r0, v0 = np.array([18.0, 71.0]), np.array([0.6, -0.5])
    _, sol = _solve_case(paper_env, params, r0, v0, 10.0, np.array([40.0, 60.0]), paper_havens)
    r, v = sol.plan.knots()
    assert np.linalg.norm(v, axis=1).max() <= params.v_max * (1 + 1e-6)
    assert np.linalg.norm(sol.plan.acc, axis=1).max() <= params.a_max * (1 + 1e-6)
    assert np.linalg.norm(v[-1]) <= 1e-9
    ok, clear, reason = verify(sol.plan, paper_env, paper_havens, params)
    assert ok, reason


def test_infeasible_terminal_is_a_failure(paper_env, paper_havens, params) -> None:
    qp = PlanQP(paper_env, params)
    N = params.horizon
    r0 = np.array([18.0, 71.0])
    far = np.array([45.0, 70.0])  # 42 units away in 2 s at 1 unit/s: infeasible
    sol = qp.solve(r0, np.zeros(2), 0.0, np.tile(far, (N, 1)), np.tile(r0, (N, 1)), far - 0.1, far + 0.1)
    assert sol.plan is None and sol.status != "solved"


def _dense_min_clearance(plan: Plan, env, per: int = 400) -> float:
    ts = plan.t0 + np.linspace(0.0, plan.t_end - plan.t0, per * plan.n + 1)
    pos, _ = plan.sample_many(ts)
    return float(env.clearance(pos, ts).min())


def test_verify_against_brute_force(paper_env, paper_havens, params) -> None:
    # plans that pass over ob1 (static) and under ob4 (moving) at many offsets, braking to rest:
    # whenever verify passes, the dense exact clearance keeps the margin
    env, hm = paper_env, paper_havens
    passed = failed = 0
    N, h = params.horizon, params.step_ticks * env.period_s
    # ob4 moves along +x at t = 40 s: the plan under it runs the other way (its rest is then a haven)
    cases = [(np.array([23.5, 76.5]), 0.0, 4.0, 1.0, 1.0), (env.positions(np.array([40.0]))[0, 3], 40.0, 4.0, -1.0, -1.0)]
    for centre, t0, R, side, way in cases:
        for off in np.linspace(R + 0.3, R + 1.8, 31):
            v0 = np.array([0.7 * way, 0.0])
            acc = np.tile(-v0 / (N * h), (N, 1))
            r0 = centre + np.array([-0.35 * way, side * off])
            plan = Plan(t0, h, r0, v0, acc)
            ok, clear, reason = verify(plan, env, hm, params)
            dense = _dense_min_clearance(plan, env)
            if ok:
                passed += 1
                assert dense >= MARGIN
                assert clear <= dense - MARGIN + 1e-12
            else:
                failed += 1
                assert reason in ("clearance", "terminal_not_haven")
    assert passed >= 10 and failed >= 10  # both sides of the boundary were exercised


def test_verify_rejects(paper_env, paper_havens, params) -> None:
    env, hm = paper_env, paper_havens
    ok_plan = rest_plan(0.0, 0.1, np.array([45.0, 70.0]), params.horizon)
    assert verify(ok_plan, env, hm, params)[0]
    fast = Plan(0.0, 0.1, np.array([45.0, 70.0]), np.array([1.5, 0.0]), np.zeros((params.horizon, 2)))
    assert verify(fast, env, hm, params)[2] == "speed"
    moving = Plan(0.0, 0.1, np.array([45.0, 70.0]), np.array([0.5, 0.0]), np.zeros((params.horizon, 2)))
    assert verify(moving, env, hm, params)[2] == "not_at_rest"
    inside = rest_plan(0.0, 0.1, np.array([23.5, 76.5 + 4.2]), params.horizon)
    assert verify(inside, env, hm, params)[2] == "clearance"
    # ob6 sweeps this point later in the run: no haven from t = 0 on
    trail = np.array([0.1 * 300.0, 13 * math.sin(0.01 * 300.0 - 5) + 30])
    assert not hm.is_haven(trail, 2.0)
    res = verify(rest_plan(0.0, 0.1, trail + np.array([0.0, 8.0]), params.horizon), env, hm, params)
    assert res[0] or res[2] == "terminal_not_haven"


def test_octagon_is_inscribed() -> None:
    ang = np.linspace(0, 2 * np.pi, 721)
    # the support of the regular octagon with edges at OCT: its vertices lie on the unit circle
    verts = np.stack([np.cos(np.pi / 8 + np.pi / 4 * np.arange(8)), np.sin(np.pi / 8 + np.pi / 4 * np.arange(8))], 1)
    assert np.allclose(np.linalg.norm(verts, axis=1), 1.0)
    assert np.allclose(np.abs(verts @ np.array([1.0, 0.0])).max(), OCT)
    assert ang.size


def test_params_validation() -> None:
    with pytest.raises(ValueError):
        PlanParams(step_ticks=5, replan_ticks=7)
