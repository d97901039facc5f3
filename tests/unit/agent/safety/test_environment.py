"""The planner's Environment: discs, rigorous speed bounds, normalised half-planes, the position table."""

from __future__ import annotations

import numpy as np
import pytest

from agent.safety.environment import Environment
from corral.generate import generate_toml
from wire.expr import Expr
from wire.scenario import loads_scenario


def _sampled_speed(env: Environment, k: int, t_end: float) -> float:
    ts = np.linspace(0.0, t_end, 20001)
    return float(np.linalg.norm(np.stack([e.jet_array(ts)[1] for e in env.paths[k]]), axis=0).max())


def test_paper_environment(paper_scenario, paper_env) -> None:
    env = paper_env
    assert env.n_obstacles == 6 and env.radii.tolist() == [4.0, 4.0, 5.5, 4.0, 6.0, 4.0]
    assert env.static.tolist() == [True, False, True, False, True, False]
    # normalised half-planes give the Euclidean clearance (b - a.q)/|a| of the raw rows
    q = np.array([[100.0, 70.0], [10.0, 5.0]])
    raw = [(np.array(c.a), c.b) for c in paper_scenario.constraint]
    want = np.array([[(b - a @ x) / np.linalg.norm(a) for a, b in raw] for x in q])
    np.testing.assert_allclose(env.con_b[None, :] - q @ env.con_a.T, want, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(env.con_a, axis=1), 1.0)


def test_speed_bounds_cover_the_paths(paper_env) -> None:
    env = paper_env
    for k in range(env.n_obstacles):
        top = _sampled_speed(env, k, env.duration_s + 30.0)
        assert env.speed[k] >= top - 1e-12
        # not loose either: sqrt(sum_i sup|p_i'|^2) <= sqrt(d) sup|p'|
        assert env.speed[k] <= top * np.sqrt(2.0) * 1.001 + 1e-9


def test_table_is_the_exact_path(paper_env) -> None:
    env = paper_env
    idx = np.array([0, 1, 7, 12345, 45000, env.table.shape[0] - 1, env.table.shape[0] + 10])
    got = env.positions_at(idx)
    for n, i in enumerate(idx):
        t = i * env.dt_table
        for k, path in enumerate(env.paths):
            assert got[n, k].tolist() == pytest.approx([Expr(e.text)(t) for e in path], abs=1e-9)


def test_clearance_formula(paper_env) -> None:
    env = paper_env
    q, t = np.array([23.5 + 5.0, 76.5]), 10.0
    c = env.clearance(q[None, :], np.array([t]))[0]
    assert c[0] == pytest.approx(1.0)  # 5 from ob1's centre, radius 4
    assert c[6] == pytest.approx(106.0 - q[0])


@pytest.mark.parametrize("seed", [3, 14, 35])
def test_generated_scenarios(seed: int) -> None:
    sc = loads_scenario(generate_toml(seed), f"gen{seed}")
    env = Environment.from_scenario(sc)
    assert env.n_obstacles == len(sc.obstacle)
    for k in range(env.n_obstacles):
        assert env.speed[k] >= _sampled_speed(env, k, env.duration_s + 30.0) - 1e-12
    lo, hi = env.region(pad=1.0)
    assert np.all(env.starts >= lo) and np.all(env.starts <= hi)
