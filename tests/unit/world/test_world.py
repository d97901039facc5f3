"""World integration: RK4 with held torques against an independent high-order solver."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
from scipy.integrate import solve_ivp

from plant.models import Planar2
from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.core import World

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def _world(substeps: int, dt: float = 0.02) -> World:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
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
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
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


# -- state, faults and time (written for mutants of world.core) ---------------------------------------

def test_initial_state_and_parameters_come_from_the_scenario() -> None:
    """q0 per follower, dq0 = 0 when the scenario gives none, the true parameters for every follower."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    w = World(sc)
    n = len(sc.follower)
    np.testing.assert_array_equal(w.q, [f.q0 for f in sc.follower])
    np.testing.assert_array_equal(w.dq, np.zeros((n, 2)))
    np.testing.assert_array_equal(w.theta, np.tile([1.3, 0.06, 0.3], (n, 1)))
    assert w.q.dtype == w.dq.dtype == w.theta.dtype == np.float64
    assert (w.dt, w.substeps, w.tau_max, w.K) == (0.02, 2, 60.0, 10.0)
    assert w.k == 0 and w.t == 0.0 and w.fault_ticks == 0 and not w.faulted.any()
    follower = msgspec.structs.replace(sc.follower[0], dq0=[1.5, -2.0])
    w = World(msgspec.structs.replace(sc, follower=[follower, *sc.follower[1:]]))
    np.testing.assert_array_equal(w.dq[0], [1.5, -2.0])
    np.testing.assert_array_equal(w.dq[1:], 0.0)


def test_time_counts_control_periods() -> None:
    w = _world(2, dt=0.05)
    for _ in range(7):
        w.advance(np.zeros_like(w.q))
    assert w.k == 7 and w.t == 7 * 0.05


def test_a_non_finite_torque_gets_exactly_the_brake() -> None:
    """Follower 0 commands NaN: it is integrated with the world's brake, the same as commanding that torque.

    Far from every barrier the brake is the damper -sigma K Mhat(q) dq (K = 10, dq = (9, -7), Mhat the
    box centre's inertia written out here; scaled as a whole to |tau|_inf = 60)."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    a, b = World(sc), World(sc)
    for w in (a, b):
        w.q[0] = [45.0, 35.0]  # 25 from every barrier: beyond the brake's reach bound at this speed (19.7)
        w.dq[0] = [9.0, -7.0]
    tau = np.zeros_like(a.q)
    tau[0] = [np.nan, 1.0]
    a.advance(tau)
    a1, a2, a3 = np.asarray(sc.model.param_bounds, dtype=float).mean(axis=1)
    c = np.cos(b.q[0][1])
    brake = -10.0 * np.array([[a1 + 2 * a2 * c, a3 + a2 * c], [a3 + a2 * c, a3]]) @ np.array([9.0, -7.0])
    tau[0] = brake * 60.0 / np.abs(brake).max()
    b.advance(tau)
    np.testing.assert_allclose(a.q, b.q, rtol=1e-14, atol=1e-14)  # to rounding: Mhat is written out here
    np.testing.assert_allclose(a.dq, b.dq, rtol=1e-14, atol=1e-14)
    assert a.faulted[0] and a.fault_ticks == 1 and b.fault_ticks == 0


def test_a_state_leaving_float64_keeps_the_previous_state_and_faults_accumulate() -> None:
    """dq = 1e160 makes C dq overflow within a step: that follower keeps its state, the others move;
    faults are counted per follower-tick and the faulted set only grows."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    w = World(sc)
    w.dq[2] = [1e160, 1e160]
    q2, dq2 = w.q[2].copy(), w.dq[2].copy()
    tau = np.full_like(w.q, 5.0)
    w.advance(tau)
    np.testing.assert_array_equal(w.q[2], q2)
    np.testing.assert_array_equal(w.dq[2], dq2)
    assert not np.array_equal(w.q[0], sc.follower[0].q0)  # the others were integrated
    assert w.faulted.tolist() == [i == 2 for i in range(len(sc.follower))] and w.fault_ticks == 1
    tau[4] = [np.nan, 0.0]  # (an infinite torque is no fault: the actuator saturates it)
    w.advance(tau)  # follower 2 again (still overflowing) and follower 4 (non-finite torque)
    assert w.fault_ticks == 3
    assert w.faulted.tolist() == [i in (2, 4) for i in range(len(sc.follower))]
    assert w.fault_summary(sc.follower_ids) == {"ticks": 3, "followers": [sc.follower_ids[2], sc.follower_ids[4]]}
    w.advance(np.zeros_like(w.q))  # follower 2 only
    assert w.fault_ticks == 4 and w.faulted[4]  # a follower once faulted stays in the set


def test_a_non_finite_position_alone_is_a_fault() -> None:
    """Planar2's dynamics read only q2, so a NaN q1 leaves dq finite: the state is still not
    finite, the follower is flagged and keeps its state (dq is not integrated on either)."""
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    w = World(sc)
    w.q[2] = [np.nan, 0.3]
    w.dq[2] = [0.5, 0.5]
    w.advance(np.full_like(w.q, 5.0))
    assert w.faulted.tolist() == [i == 2 for i in range(len(sc.follower))] and w.fault_ticks == 1
    np.testing.assert_array_equal(w.dq[2], [0.5, 0.5])
