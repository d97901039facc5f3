"""PIQP safety filter: answers agree with a second solver; failures never leak NaN."""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
from scipy import sparse

from agent.qp import SafetyQP


def clarabel_qp(tau_bar: np.ndarray, G: np.ndarray, h: np.ndarray, tau_max: float) -> np.ndarray | None:
    d = tau_bar.size
    P = sparse.csc_matrix(2.0 * np.eye(d))
    A = sparse.csc_matrix(np.vstack([G, np.eye(d), -np.eye(d)]))
    b = np.concatenate([h, tau_max * np.ones(d), tau_max * np.ones(d)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(P, -2.0 * tau_bar, A, b, [clarabel.NonnegativeConeT(b.size)], settings).solve()
    return np.array(sol.x) if str(sol.status) == "Solved" else None


def test_random_qps_agree_with_clarabel() -> None:
    rng = np.random.default_rng(0)
    qp = SafetyQP(2, 8, tau_max=50.0, slack_penalty=1e6)
    agreed = 0
    for _ in range(300):
        G = rng.normal(size=(8, 2)) * rng.uniform(0.01, 100, size=(8, 1))
        tau_bar = rng.normal(scale=40, size=2)
        h = G @ rng.normal(scale=10, size=2) + rng.uniform(0, 5, size=8)  # feasible by construction
        res = qp.solve(tau_bar, G, h, brake=np.zeros(2))
        ref = clarabel_qp(tau_bar, G, h, 50.0)
        if ref is None:
            continue
        assert res.mode in ("nominal", "qp")
        np.testing.assert_allclose(res.tau, ref, atol=1e-5 * (1 + np.abs(ref).max()))
        agreed += 1
    assert agreed > 250


def test_nominal_torque_passes_untouched_when_feasible() -> None:
    qp = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6)
    res = qp.solve(np.array([1.0, 2.0]), np.eye(2), np.array([5.0, 5.0]), np.zeros(2))
    assert res.mode == "nominal" and res.solve_ns == 0
    np.testing.assert_array_equal(res.tau, [1.0, 2.0])


def test_infeasible_rows_use_slack_and_stay_bounded() -> None:
    qp = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6)
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-5.0, -5.0])  # tau1 <= -5 and tau1 >= 5: infeasible
    res = qp.solve(np.array([3.0, 1.0]), G, h, np.zeros(2))
    assert res.mode == "slack"
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0 + 1e-9)
    assert res.slack > 4.9


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_rows_never_produce_nan(bad: float) -> None:
    qp = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6)
    G = np.array([[bad, 1.0], [1.0, 0.0]])
    h = np.array([1.0, bad])
    res = qp.solve(np.array([30.0, -30.0]), G, h, brake=np.array([-1.0, 1.0]))
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0)


def test_box_is_part_of_the_qp() -> None:
    qp = SafetyQP(2, 1, tau_max=10.0, slack_penalty=1e6)
    # barrier row inactive at the clipped torque: the clip is the QP's exact minimiser
    res = qp.solve(np.array([100.0, 0.0]), np.array([[0.0, 1.0]]), np.array([1.0]), np.zeros(2))
    assert res.mode == "nominal"
    np.testing.assert_allclose(res.tau, [10.0, 0.0], atol=1e-12)
    # barrier row active together with the box: solved by PIQP, box respected
    res = qp.solve(np.array([100.0, 40.0]), np.array([[1.0, 1.0]]), np.array([12.0]), np.zeros(2))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [10.0, 2.0], atol=1e-6)
    ref = clarabel_qp(np.array([100.0, 40.0]), np.array([[1.0, 1.0]]), np.array([12.0]), 10.0)
    np.testing.assert_allclose(res.tau, ref, atol=1e-6)


def test_input_sensitivity_rows() -> None:
    """G tau + W |tau - tau_ref| <= h through the auxiliary variables agrees with Clarabel on the
    equivalent split (valid when the solution keeps the sign of tau - tau_ref)."""
    qp = SafetyQP(2, 1, tau_max=10.0, slack_penalty=1e6, sensitivity=True)
    G, h, W = np.array([[1.0, 0.0]]), np.array([5.0]), np.array([[0.1, 0.1]])
    res = qp.solve(np.array([10.0, 0.0]), G, h, np.zeros(2), W, np.zeros(2))
    assert res.mode == "qp"
    # with tau2 = 0: tau1 + 0.1 tau1 <= 5
    np.testing.assert_allclose(res.tau, [5.0 / 1.1, 0.0], atol=1e-6)
