"""Goals: the projection onto the inflated free set (against a brute-force grid) and the way around a disc."""

from __future__ import annotations

import numpy as np

from agent.safety.committed import CommittedPlanner
from agent.safety.environment import Environment
from agent.safety.goal import project
from agent.safety.havens import build_haven_map

from conftest import MARGIN, world


def _brute_project(x, cen, rad, con_a, con_b, step=0.01, span=3.0):
    xs = np.arange(-span, span, step)
    pts = x[None, :] + np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    ok = np.all(np.linalg.norm(pts[:, None, :] - cen[None], axis=2) >= rad[None], axis=1)
    if con_a.shape[0]:
        ok &= np.all(pts @ con_a.T <= con_b[None], axis=1)
    return float(np.linalg.norm(pts[ok] - x, axis=1).min())


def test_projection_is_the_nearest_free_point() -> None:
    rng = np.random.default_rng(5)
    cen = np.array([[0.0, 0.0], [3.5, 0.5], [1.0, 3.0]])
    rad = np.array([2.0, 1.8, 1.2])
    con_a = np.array([[1.0, 0.0], [0.6, 0.8]])
    con_b = np.array([4.0, 3.5])
    for _ in range(10):
        x = rng.uniform(-2.0, 4.0, size=2)
        p = project(x, cen, rad, con_a, con_b, eps=1e-4)
        assert np.all(np.linalg.norm(p - cen, axis=1) >= rad) and np.all(con_a @ p <= con_b)
        assert np.linalg.norm(p - x) <= _brute_project(x, cen, rad, con_a, con_b) + 0.01 * 1.5 + 1e-4


def test_follower_behind_a_disc_goes_around(paper_scenario) -> None:
    # a static disc of radius 3 between the start and a fixed target: the straight line is blocked
    sc = world(paper_scenario, [(["0", "0"], 3.0)], duration_s=40.0)
    env = Environment.from_scenario(sc)
    hm = build_haven_map(env, margin=MARGIN, cell=0.25)
    from agent.safety.plan import PlanParams

    params = PlanParams(margin=MARGIN)
    cp = CommittedPlanner(env, hm, params)
    assert cp.initial_plan(np.array([-6.0, 0.0]), 0.0)[0]
    target = np.array([6.0, 0.0])
    reached = None
    worst = np.inf
    for k in range(int(30.0 / env.period_s)):
        t = k * env.period_s
        r, _, _ = cp.step(t, target, np.zeros(2))
        worst = min(worst, float(np.linalg.norm(r) - 3.0))
        if reached is None and np.linalg.norm(r - target) < 0.3:
            reached = t
    assert worst >= MARGIN
    assert cp.goal.detours >= 1
    # the way around is ~ pi * 3.6 / 2 * 2 + 2 * ... about 16 units at <= 1 unit/s
    assert reached is not None and reached < 25.0
