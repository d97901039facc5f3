"""The commit rule, the first plan, and a closed loop on the paper's geometry."""

from __future__ import annotations

import numpy as np

import agent.safety.committed as committed
from agent.safety.committed import CommittedPlanner
from wire.expr import Expr

from conftest import MARGIN


def test_rejected_candidate_is_never_executed(paper_env, paper_havens, params, monkeypatch) -> None:
    cp = CommittedPlanner(paper_env, paper_havens, params)
    assert cp.initial_plan(np.array([45.0, 70.0]), 0.0) == (True, "")
    cp.step(0.0, np.array([45.0, 70.0]), np.zeros(2))
    cp.step(0.1, np.array([46.0, 70.0]), np.zeros(2))
    before = cp.plan
    assert cp.commits >= 2  # the first replan committed a plan toward the new target
    monkeypatch.setattr(committed, "verify", lambda *a, **k: (False, -1.0, "clearance"))
    target = np.array([40.0, 75.0])
    for k in range(6, 60):
        t = k * paper_env.period_s
        r, dr, ddr = cp.step(t, target, np.zeros(2))
        want = before.sample(t)
        assert np.array_equal(r, want[0]) and np.array_equal(dr, want[1]) and np.array_equal(ddr, want[2])
    assert cp.plan is before
    assert cp.rejections >= 10  # every candidate solved and was rejected


def test_first_plan(paper_env, paper_havens, params) -> None:
    cp = CommittedPlanner(paper_env, paper_havens, params)
    assert cp.initial_plan(np.array([45.0, 70.0]), 0.0) == (True, "")
    assert not cp.plan.acc.any()  # a haven start rests
    # right next to ob1 (inside the inflated disc): not certified
    cp2 = CommittedPlanner(paper_env, paper_havens, params)
    ok, reason = cp2.initial_plan(np.array([23.5, 76.5 + 4.2]), 0.0)
    assert not ok and reason and not cp2.certified
    # the paper's start (15, 60) is certified
    cp3 = CommittedPlanner(paper_env, paper_havens, params)
    assert cp3.initial_plan(np.array([15.0, 60.0]), 0.0)[0]


def _run(env, hm, params, seconds: float):
    leader = [Expr(e) for e in ("60 + 45*cos(pi - pi*t/600) - 10", "60 + 45*sin(pi - pi*t/600) + 10")]
    cp = CommittedPlanner(env, hm, params)
    assert cp.initial_plan(np.array([15.0, 60.0]), 0.0)[0]
    rs, ts, dists = [], [], []
    for k in range(int(seconds / env.period_s)):
        t = k * env.period_s
        tg = np.array([e(t) for e in leader])
        tv = np.array([e.jet(t)[1] for e in leader])
        r, dr, ddr = cp.step(t, tg, tv)
        assert np.linalg.norm(dr) <= params.v_max * (1 + 1e-6) and np.linalg.norm(ddr) <= params.a_max * (1 + 1e-6)
        rs.append(r)
        ts.append(t)
        dists.append(np.linalg.norm(r - tg))
    return cp, np.array(rs), np.array(ts), np.array(dists)


def test_closed_loop_on_paper_is_safe_and_deterministic(paper_env, paper_havens, params) -> None:
    # the corner leader's path runs into ob1 (centre (23.5, 76.5)) around t = 80 s
    cp, rs, ts, dists = _run(paper_env, paper_havens, params, 100.0)
    clear = paper_env.clearance(rs, ts)
    assert clear.min() >= MARGIN
    assert cp.commits > 900 and cp.failures + cp.rejections < 50
    assert dists[-1] < 1.0  # tracking the target again after the encounter
    assert cp.state().shape == (6 + 2 * params.horizon + 4,)


def test_same_inputs_same_bits(paper_env, paper_havens, params) -> None:
    a, ra, _, _ = _run(paper_env, paper_havens, params, 15.0)
    b, rb, _, _ = _run(paper_env, paper_havens, params, 15.0)
    assert np.array_equal(a.state(), b.state()) and np.array_equal(ra, rb)
