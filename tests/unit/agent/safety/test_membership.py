"""Set-membership identification (agent/safety/membership.py) against independent computations.

* the residual bound covers the true parameters' residual on trajectories integrated by an
  independent solver (scipy's DOP853 at tight tolerances), for random models of the box and
  random held torques (Hypothesis);
* the interval propagation contains the exact extremes of each parameter over the box and the
  slabs (linear programs, scipy's HiGHS), and keeps a parameter vector that satisfies the slabs;
* the grid sups bound the same quantities at random configurations and models off the grid;
* in closed loop (the filter in a short run) the box shrinks and keeps the true parameters.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import linprog

from agent.safety.membership import SetMembership, membership_bounds, residual_bound, shrink_box
from corral.inproc import run_inproc
from plant.models import make_model
from wire.scenario import load_scenario
from wire.overrides import with_overrides

# the box of campaign gen-0043 (true parameters on its lower a1 edge; det M near 0 at a corner)
BOX = np.array([[0.5805, 1.443], [0.0334, 0.0762], [0.1995, 0.5212]])
PAPER = __import__("pathlib").Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"
PM_BOX = np.array([[0.8, 1.6], [-2.0, 2.0], [-1.0, 3.0]])


def _period(model, theta, q, dq, tau, T):
    def rhs(_t, x):
        return np.concatenate([x[2:], model.accel_batch(x[None, :2], x[None, 2:], tau[None], theta[None])[0]])

    sol = solve_ivp(rhs, (0.0, T), np.concatenate([q, dq]), method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[:2, -1], sol.y[2:, -1]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["planar2", "pointmass"]),
       T=st.sampled_from([0.01, 0.02]), speed=st.floats(0.0, 3.0), tau_scale=st.floats(0.0, 60.0))
def test_the_residual_bound_covers_the_true_parameters(seed, kind, T, speed, tau_scale) -> None:
    rng = np.random.default_rng(seed)
    box = BOX if kind == "planar2" else PM_BOX
    model = make_model(kind)
    mb = membership_bounds(model, box)
    theta = box[:, 0] + rng.uniform(0, 1, 3) * (box[:, 1] - box[:, 0])
    q = rng.uniform(-np.pi, np.pi, 2)
    dq = rng.normal(size=2)
    dq *= speed / max(np.linalg.norm(dq), 1e-12)
    tau = rng.uniform(-1, 1, 2) * tau_scale
    _, dq1 = _period(model, theta, q, dq, tau, T)
    a = (dq1 - dq) / T
    eps = residual_bound(mb, T, float(np.linalg.norm(dq)), float(np.linalg.norm(tau)), float(np.linalg.norm(a)))
    r = model.regressor(q, dq, a, dq) @ theta - tau
    assert np.all(np.abs(r) <= eps + 1e-9)


def test_the_residual_bound_is_not_vacuous() -> None:
    """At the campaign's speeds and torques eps is far below the torques (the slabs carry information)."""
    mb = membership_bounds(make_model("planar2"), BOX)
    eps = residual_bound(mb, 0.02, 0.3, 0.5, 0.5)
    assert 0.0 < eps < 0.5 * 0.5  # below half the torque: the slab cuts the box
    # a torque the box's most mobile model (|M^{-1}| = 49) could turn into any speed within the period:
    # no bound, no claim
    assert math.isinf(residual_bound(mb, 0.02, 0.3, 5.0, 1.0))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), eps=st.floats(1e-3, 1.0))
def test_interval_propagation_contains_the_exact_extremes(seed, eps) -> None:
    rng = np.random.default_rng(seed)
    box = np.sort(rng.uniform(-2, 2, (3, 2)), axis=1)
    theta = box[:, 0] + rng.uniform(0, 1, 3) * (box[:, 1] - box[:, 0])
    Y = rng.normal(size=(2, 3))
    tau = Y @ theta + rng.uniform(-eps, eps, 2)
    out = shrink_box(box, Y, tau, eps)
    assert np.all(out[:, 0] <= theta + 1e-12) and np.all(theta <= out[:, 1] + 1e-12)
    A = np.vstack([Y, -Y])
    b = np.concatenate([tau + eps, eps - tau])
    for i in range(3):
        for sign in (1.0, -1.0):
            c = np.zeros(3)
            c[i] = sign
            res = linprog(c, A_ub=A, b_ub=b, bounds=list(map(tuple, box)), method="highs")
            assert res.success
            x = res.x[i]
            assert out[i, 0] - 1e-9 <= x <= out[i, 1] + 1e-9
    # and it is a real cut: never wider than the box
    assert np.all(out[:, 0] >= box[:, 0]) and np.all(out[:, 1] <= box[:, 1])


def test_a_contradicting_slab_empties_the_box() -> None:
    box = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    out = shrink_box(box, np.array([[1.0, 1.0, 1.0]]), np.array([5.0]), 0.1)
    assert np.any(out[:, 0] > out[:, 1])


def test_the_grid_sups_bound_random_models_and_configurations() -> None:
    model = make_model("planar2")
    mb = membership_bounds(model, BOX)
    rng = np.random.default_rng(3)
    for _ in range(400):
        theta = BOX[:, 0] + rng.uniform(0, 1, 3) * (BOX[:, 1] - BOX[:, 0])
        q = rng.uniform(-np.pi, np.pi, 2)
        ang = rng.uniform(0, 2 * np.pi)
        u = np.array([math.cos(ang), math.sin(ang)])
        minv, _ = model.minv_h(q, np.zeros(2), theta)
        assert np.linalg.norm(minv, 2) <= mb.minv_max * 1.02
        assert np.linalg.norm(np.linalg.inv(minv), 2) <= mb.M_max * 1.02
        _, hc = model.minv_h(q, u, theta)
        assert np.linalg.norm(hc) <= mb.C2 * 1.02
        d = 1e-6
        mp, hp = model.minv_h(q + d * u, u, theta)
        mm, hm = model.minv_h(q - d * u, u, theta)
        assert np.linalg.norm((mp - mm) / (2 * d), 2) <= mb.Dm * 1.02
        assert np.linalg.norm((hp - hm) / (2 * d)) <= mb.Hq * 1.02 + 1e-9


def test_set_membership_keeps_the_truth_and_shrinks_along_a_trajectory() -> None:
    """Random held torques on the true plant (an independent integrator): the box keeps the true
    parameters at every step and shrinks well inside the original one along the inertia parameters
    (a2, the Coriolis coefficient, is barely excited at these speeds)."""
    model = make_model("planar2")
    theta = np.array([0.5805, 0.0473, 0.3084])
    T = 0.02
    sm = SetMembership(model, BOX, T)
    rng = np.random.default_rng(7)
    q, dq = np.array([0.3, 1.0]), np.zeros(2)
    tau_prev = np.zeros(2)
    for _ in range(300):
        sm.update(q, dq, tau_prev)
        assert np.all(sm.box[:, 0] <= theta + 1e-12) and np.all(theta <= sm.box[:, 1] + 1e-12)
        tau = np.clip(-2.0 * dq + rng.normal(scale=1.0, size=2), -5, 5)
        q, dq = _period(model, theta, q, dq, tau, T)
        tau_prev = tau
    assert sm.resets == 0
    width = sm.box[:, 1] - sm.box[:, 0]
    assert np.all(width <= BOX[:, 1] - BOX[:, 0])
    assert width[0] <= 0.5 * (BOX[0, 1] - BOX[0, 0]) and width[2] <= 0.5 * (BOX[2, 1] - BOX[2, 0])


def test_a_torque_the_plant_did_not_hold_restores_the_box() -> None:
    """A measurement that contradicts the box (the plant held another torque) resets it to the known box."""
    model = make_model("pointmass")
    sm = SetMembership(model, PM_BOX, 0.02)
    q, dq = np.zeros(2), np.zeros(2)
    sm.update(q, dq, np.zeros(2))
    # claimed torque 0, but the velocity jumped by what 1000 units of force would give
    sm.update(q, np.array([20.0, 0.0]), np.zeros(2))
    assert sm.resets == 1
    assert np.array_equal(sm.box, PM_BOX)


@pytest.mark.slow
def test_coast_scenario_is_safe_with_set_membership_and_needs_the_slack_qp_less() -> None:
    """Closed loop (gen-0043, 120 s, 9 followers): with the box shrunk by the measurements the run is
    safe, and the hard QP is infeasible on fewer steps than with the rows robust over the whole box.

    Whether the rows over the whole box let follower 5 coast through the wall under the slack QP depends
    on the solver build (the closed loop is chaotic in the solver's last bits): with numpy 2.4.6 /
    piqp 0.7.0 both runs are safe, with the same min s 0.3546, so the test does not assert a violation
    for the control.  What set-membership does for this file on both builds: 78 -> 43 infeasible steps here."""
    sc = with_overrides(load_scenario("scenarios/coast.toml"), filter="ob-cbf")
    assert sc.safety.obcbf.set_membership  # the default
    obcbf = msgspec.structs.replace(sc.safety.obcbf, set_membership=False)
    off = run_inproc(msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, obcbf=obcbf))).summary
    on = run_inproc(sc).summary
    assert on["violations"] == 0 and on["min_s"]["overall"] > 0.0
    assert on["qp"]["infeasible"] < off["qp"]["infeasible"]


def test_a_call_that_is_not_the_next_tick_closes_no_period() -> None:
    """Ticks 0, 1, then 3 (a real-time follower skipped tick 2, under a torque it did not see): with the
    ticks given the call at 3 closes nothing; without them it takes two periods for one (T) and the
    held torque of one for both, and the slab contradicts the plant (the box falls back to the known one)."""
    model = make_model("pointmass")
    theta = np.array([1.2, 0.3, 1.0])
    T = 0.02
    q, dq = np.zeros(2), np.zeros(2)
    states = [(q, dq)]
    for tau in (np.array([5.0, 0.0]), np.array([-40.0, 10.0]), np.array([5.0, 0.0])):
        q, dq = _period(model, theta, q, dq, tau, T)
        states.append((q, dq))
    for ticks in (True, False):
        sm = SetMembership(model, PM_BOX, T)
        sm.update(*states[0], np.zeros(2), *([0] if ticks else []))
        sm.update(*states[1], np.array([5.0, 0.0]), *([1] if ticks else []))
        box1 = sm.box.copy()
        assert np.all(box1[:, 0] <= theta) and np.all(theta <= box1[:, 1])
        moved = sm.update(*states[3], np.array([5.0, 0.0]), *([3] if ticks else []))
        if ticks:
            assert not moved and np.array_equal(sm.box, box1) and sm.resets == 0
        else:
            assert sm.resets == 1  # the control: the mistaken period contradicts the plant


def test_the_filter_closes_the_period_with_the_torque_the_world_held() -> None:
    """Paper follower 1, far from every barrier: the filter sends a torque, the world brakes the plant
    instead (a late command): the next step's update, told (``FollowerController.plant_held``), is
    consistent with the plant; not told, the torque it sent contradicts the plant (the box falls back).
    The two differ only in the torque the period was closed with."""
    from agent.law.controller import FollowerController
    from agent.setup import follower_specs
    from agent.spec import ObstacleState

    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    spec = follower_specs(sc)[0]
    theta = np.array(sc.model.true_params, dtype=float)
    T = spec.dt
    far = ObstacleState(np.full((spec.geometry.n_obstacles, 2), -1e4), np.zeros((spec.geometry.n_obstacles, 2)),
                        np.zeros((spec.geometry.n_obstacles, 2)))
    q0, dq0 = np.array([40.0, 60.0]), np.array([0.05, -0.03])  # slow: a slab narrow enough to learn from
    tau_brake = np.clip(-spec.gains.K * dq0, -spec.gains.tau_max, spec.gains.tau_max)
    q1, dq1 = _period(spec.model, theta, q0, dq0, tau_brake, T)
    boxes = {}
    for told in (True, False):
        ctrl = FollowerController(spec)
        f = ctrl.filter
        assert f.membership is not None  # on by default
        out0 = f.apply(0.0, q0, dq0, np.array([3.0, -2.0]), far, np.zeros(2))
        assert np.abs(out0.tau - tau_brake).max() > 2.0  # what it sent is far from what the plant held
        if told:
            ctrl.plant_held(tau_brake)
        f.apply(T, q1, dq1, np.array([3.0, -2.0]), far, out0.tau)
        boxes[told] = (f.membership.box.copy(), f.membership.resets)
    box, resets = boxes[True]
    assert resets == 0 and np.all(box[:, 0] <= theta) and np.all(theta <= box[:, 1])
    assert boxes[False][1] == 1  # the control: the torque it sent contradicts the plant's response
