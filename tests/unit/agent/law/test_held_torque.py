"""The ob-cbf filter measures its model error at the torque the plant held, not at the one it sent.

When the world holds an older command or brakes a follower (a late command in real time), the
observer (53) has integrated the period with the torque the filter sent.  Told the held torque
(``FollowerController.plant_held``, from ``TickMsg.tau_held``), the filter re-integrates that period
with it: Delta_hat is then (53) discretised with the torque that drove the plant.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from agent.law.controller import FollowerController
from agent.setup import follower_specs
from agent.spec import ObstacleState
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"


def _period(model, theta, q, dq, tau, T):  # noqa: ANN001, ANN202 -- the true plant over one period
    def rhs(_t, x):  # noqa: ANN001, ANN202
        return np.concatenate([x[2:], model.accel_batch(x[None, :2], x[None, 2:], tau[None], theta[None])[0]])

    sol = solve_ivp(rhs, (0.0, T), np.concatenate([q, dq]), method="DOP853", rtol=1e-12, atol=1e-13)
    return sol.y[:2, -1], sol.y[2:, -1]


@lru_cache(maxsize=1)
def _setup():  # noqa: ANN202 -- one scenario for the module (the specs take seconds)
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    spec = follower_specs(sc)[0]
    n = spec.geometry.n_obstacles
    # obstacles near enough for their rows to matter, none binding
    ob = ObstacleState(np.array([[60.0, 75.0]] * n) + 8.0 * np.arange(n)[:, None], np.zeros((n, 2)), np.zeros((n, 2)))
    return sc, spec, ob


def test_the_observer_closes_a_braked_period_with_the_brake() -> None:
    sc, spec, ob = _setup()
    theta = np.array(sc.model.true_params, dtype=float)
    T = spec.dt
    q0, dq0 = np.array([40.0, 60.0]), np.array([0.4, -0.3])
    tau_bar = np.array([30.0, -20.0])
    tau_brake = np.clip(-spec.gains.K * dq0, -spec.gains.tau_max, spec.gains.tau_max)
    q1, dq1 = _period(spec.model, theta, q0, dq0, tau_brake, T)
    errors = {}
    for told in (True, False):
        ctrl = FollowerController(spec)
        f = ctrl.filter
        out0 = f.apply(0.0, q0, dq0, tau_bar, ob, np.zeros(2))
        assert np.abs(out0.tau - tau_brake).max() > 5.0  # the plant got something else than what was sent
        bt0, bt1 = f.nominal(q0, dq0, ob)[3], f.nominal(q1, dq1, ob)[3]
        # (53) forward Euler from Delta_hat(0) = 0, over the period the plant actually had
        measured = (bt1.psi - bt0.psi) / T - bt0.f - bt0.g @ tau_brake
        expected = T * f.observer.k1 * measured
        seen = {}
        inner = f._apply

        def spy(*args, **kw):  # noqa: ANN002, ANN003, ANN202 -- Delta_hat as the step starts
            seen["eta"] = f.observer.eta.copy()
            return inner(*args, **kw)

        f._apply = spy  # type: ignore[method-assign]
        if told:
            ctrl.plant_held(tau_brake)
        f.apply(T, q1, dq1, tau_bar, ob, out0.tau)
        delta_hat = f.observer.k1 * bt1.psi - seen["eta"]
        errors[told] = float(np.abs(delta_hat - expected).max())
    assert errors[True] <= 1e-8 * (1.0 + float(np.abs(expected).max()))
    assert errors[False] > 1e-2  # the control: closed with the sent torque, off by T k1 g (brake - sent)


def test_told_the_torque_it_sent_the_filter_is_unchanged_bit_for_bit() -> None:
    """Lockstep and an on-time realtime run: the world held what the follower sent; nothing may move."""
    sc, spec, ob = _setup()
    theta = np.array(sc.model.true_params, dtype=float)
    T = spec.dt
    runs = {}
    for told in (True, False):
        ctrl = FollowerController(spec)
        f = ctrl.filter
        q, dq, tau = np.array([40.0, 60.0]), np.array([0.4, -0.3]), np.zeros(2)
        taus = []
        for k in range(30):
            if told and k:
                ctrl.plant_held(tau.copy())
            tau = f.apply(k * T, q, dq, np.array([30.0, -20.0]) * np.cos(0.3 * k), ob, tau).tau
            taus.append(tau.copy())
            q, dq = _period(spec.model, theta, q, dq, tau, T)
        runs[told] = (np.array(taus), f.observer.eta.copy())
    assert np.array_equal(runs[True][0], runs[False][0]) and np.array_equal(runs[True][1], runs[False][1])


def test_a_held_torque_after_a_skipped_tick_is_not_applied_to_the_wrong_period() -> None:
    """The agent skipped a tick: the last step was not the period's start; the observer stays as it was."""
    sc, spec, ob = _setup()
    ctrl = FollowerController(spec)
    f = ctrl.filter
    out0 = f.apply(0.0, np.array([40.0, 60.0]), np.array([0.4, -0.3]), np.array([30.0, -20.0]), ob, np.zeros(2))
    eta = f.observer.eta.copy()
    assert f._held_by_plant(2, np.array([-3.0, 2.0]), out0.tau) is out0.tau and np.array_equal(f.observer.eta, eta)
    assert f._held_by_plant(1, np.array([-3.0, 2.0]), out0.tau) is not out0.tau


def _model_error(f, theta, q, dq, ob, tau):  # noqa: ANN001, ANN202 -- (53)'s Delta per row, from the true model
    minv_t, h_t = f.model.minv_h(q, dq, theta)
    bt_true = f.rows.terms(q, dq, ob, minv_t, h_t)[1]
    bt_nom = f.nominal(q, dq, ob)[3]
    return (bt_true.f + bt_true.g @ tau) - (bt_nom.f + bt_nom.g @ tau)


def test_after_skipped_ticks_the_observer_estimates_over_the_time_that_passed() -> None:
    """A real-time follower that skipped ticks steps again 3 periods later (the world held a torque
    meanwhile): Delta_hat is the model error over those 3 periods, not 3 periods of motion read as one."""
    sc, spec, ob = _setup()
    theta = np.array(sc.model.true_params, dtype=float)
    T = spec.dt
    q0, dq0 = np.array([40.0, 60.0]), np.array([0.4, -0.3])
    tau_bar = np.array([30.0, -20.0])
    tau_held = np.array([12.0, -7.0])
    errors = {}
    for gap_aware in (True, False):
        ctrl = FollowerController(spec)
        f = ctrl.filter
        out0 = f.apply(0.0, q0, dq0, tau_bar, ob, np.zeros(2))
        q1, dq1 = _period(spec.model, theta, q0, dq0, out0.tau, T)
        ctrl.plant_held(out0.tau)
        out1 = f.apply(T, q1, dq1, tau_bar, ob, out0.tau)
        q4, dq4 = _period(spec.model, theta, q1, dq1, tau_held, 3 * T)  # ticks 2 and 3 skipped, tau_held held
        qm, dqm = _period(spec.model, theta, q1, dq1, tau_held, 1.5 * T)  # the middle of the gap
        truth = _model_error(f, theta, qm, dqm, ob, tau_held)
        seen = {}
        inner = f._apply

        def spy(*args, **kw):  # noqa: ANN002, ANN003, ANN202
            seen["eta"], seen["tau_prev"] = f.observer.eta.copy(), args[5]
            return inner(*args, **kw)

        f._apply = spy  # type: ignore[method-assign]
        if not gap_aware:
            f._last_step = (3, *f._last_step[1:])  # the filter believes the last step was one period ago
        ctrl.plant_held(tau_held)
        f.apply(4 * T, q4, dq4, tau_bar, ob, out1.tau)
        delta_hat = f.observer.k1 * f.nominal(q4, dq4, ob)[3].psi - seen["eta"]
        errors[gap_aware] = float(np.abs(delta_hat - truth).max())
        if gap_aware:
            np.testing.assert_array_equal(seen["tau_prev"], tau_held)  # the rows linearised at the held torque
    scale = 1.0 + float(np.abs(truth).max())
    assert errors[True] <= 0.02 * scale, errors
    assert errors[False] > 10 * errors[True] and errors[False] > 0.1 * scale, errors  # the control
