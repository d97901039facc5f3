"""World integration: RK4 with held torques against an independent high-order solver."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
from scipy.integrate import solve_ivp

from agent.models import Planar2
from wire.scenario import load_scenario
from world.core import World

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def _world(substeps: int, dt: float = 0.02) -> World:
    sc = load_scenario(PAPER)
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, plant_substeps=substeps, control_period_s=dt))
    w = World(sc)
    rng = np.random.default_rng(0)
    w.dq = rng.normal(scale=2.0, size=w.dq.shape)
    w.q = w.q + rng.normal(scale=1.0, size=w.q.shape)
    return w


def _reference(w: World, tau: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    model, theta = Planar2(), w.theta[0]
    out_q, out_dq = [], []
    for q0, dq0, ti in zip(w.q, w.dq, tau):
        def rhs(_t: float, x: np.ndarray) -> np.ndarray:
            q, dq = x[:2], x[2:]
            return np.concatenate([dq, np.linalg.solve(model.M(q, theta), ti - model.C(q, dq, theta) @ dq - model.G(q, theta))])
        sol = solve_ivp(rhs, (0.0, T), np.concatenate([q0, dq0]), method="DOP853", rtol=1e-12, atol=1e-12)
        out_q.append(sol.y[:2, -1])
        out_dq.append(sol.y[2:, -1])
    return np.array(out_q), np.array(out_dq)


def test_rk4_matches_dop853_and_converges_at_fourth_order() -> None:
    tau = np.random.default_rng(1).uniform(-60, 60, size=(10, 2))  # torques at the actuator limit
    errs = []
    for substeps in (1, 2, 4):
        w = _world(substeps)
        ref_q, ref_dq = _reference(w, tau, w.dt)
        w.advance(tau)
        errs.append(max(np.abs(w.q - ref_q).max(), np.abs(w.dq - ref_dq).max()))
    assert errs[1] < 1e-5  # the default (2 substeps at 50 Hz): ~2e-6 per period even at full torque
    # halving the step divides the error by ~16 (RK4), well before round-off
    assert 10 < errs[0] / errs[1] < 24
    assert 10 < errs[1] / errs[2] < 24


def test_paths_are_tabulated_exactly() -> None:
    w = _world(2)
    for k in (0, 1, 2047, 2048, 5000):
        p, v, a = w.obstacles.at_tick(k)
        p2, v2, a2 = w.obstacles.state(k * w.dt)
        np.testing.assert_allclose(np.stack([p, v, a]), np.stack([p2, v2, a2]), rtol=1e-12, atol=1e-12)


def test_tabulated_paths_survive_a_block_refill() -> None:
    """Values handed out before a block boundary must not change when the next block is tabulated
    (messages in flight hold them: an aliasing bug here corrupted delayed leader states every 41 s)."""
    w = _world(2)
    k = w.leaders.BLOCK - 3
    p, v, a = w.leaders.at_tick(k)
    kept = (p.copy(), v.copy(), a.copy())
    w.leaders.at_tick(k + 10)  # crosses into the next block
    for held, ref in zip((p, v, a), kept):
        np.testing.assert_array_equal(held, ref)


def test_actuators_saturate_and_a_non_finite_command_is_braked_not_integrated() -> None:
    """The plant takes at most tau_max whatever is commanded; NaN torques get the brake, and a
    state that would leave float64 is never integrated on."""
    sc = load_scenario(PAPER)
    a, b = World(sc), World(sc)
    tau = np.zeros_like(a.q)
    tau[0] = [1e9, -1e9]
    a.advance(tau)
    tau[0] = [sc.control.tau_max, -sc.control.tau_max]
    b.advance(tau)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.dq, b.dq)  # saturated at the limit, bit for bit
    assert a.fault_ticks == 0
    w = World(sc)
    w.dq[1] = [2.0, -1.0]
    tau = np.zeros_like(w.q)
    tau[1] = [np.nan, 0.0]
    q_before = w.q.copy()
    w.advance(tau)
    assert np.all(np.isfinite(w.q)) and np.all(np.isfinite(w.dq))
    assert w.faulted.tolist() == [i == 1 for i in range(len(sc.follower))] and w.fault_ticks == 1
    # the brake -K dq slowed follower 1 down (and it moved: it was integrated, with the brake)
    assert np.linalg.norm(w.dq[1]) < np.linalg.norm([2.0, -1.0]) and not np.array_equal(w.q[1], q_before[1])
    assert w.fault_summary(sc.follower_ids) == {"ticks": 1, "followers": [sc.follower_ids[1]]}
