"""``SafetyQP.solve``'s own bookkeeping, by comparisons that need no second solver.

Written for the surviving mutants of ``solve`` (docs/testing.md): each test compares two calls
the module's docstring says must agree (no rows vs rows that all hold; a non-finite row vs no
row; a QP without input sensitivity handed ``W`` and ``tau_ref`` vs one not handed them), or
checks an answer against its closed form (a projection onto a box of unit rows).
"""

from __future__ import annotations

import numpy as np
import pytest

from plant.qp import SafetyQP

TAU_MAX = 10.0


def fields(res) -> tuple:  # noqa: ANN001
    return (tuple(res.tau), res.mode, res.status, res.solve_ns, res.slack, res.relaxed)


def solved_status() -> str:
    """The status PIQP's SOLVED maps to, read from a real hard solve (a row that binds)."""
    res = SafetyQP(2, 1, TAU_MAX, 1e6).solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.zeros(2))
    assert res.mode == "qp"
    return res.status


@pytest.mark.parametrize("tau_bar", [[3.0, -4.0], [30.0, -40.0]])
def test_no_rows_answer_like_rows_that_all_hold(tau_bar: list) -> None:
    """No barrier rows and rows that the clipped torque satisfies (here: exactly, on the edge) are
    the same answer: the clipped nominal torque, no solver call, no time, status of a solved QP."""
    tb = np.array(tau_bar)
    clipped = np.clip(tb, -TAU_MAX, TAU_MAX)
    none = SafetyQP(2, 0, TAU_MAX, 1e6).solve(tb, np.zeros((0, 2)), np.zeros(0), np.zeros(2))
    # one row held with equality by the clipped torque: feasible, so still no solver call
    edge = SafetyQP(2, 1, TAU_MAX, 1e6).solve(tb, np.array([[1.0, 1.0]]), np.array([clipped.sum()]), np.zeros(2))
    ok = solved_status()
    for res in (none, edge):
        assert res.mode == "nominal" and res.status == ok and res.solve_ns == 0 and res.slack == 0 and res.relaxed == 0
        np.testing.assert_array_equal(res.tau, clipped)
    assert fields(none) == fields(edge)


def test_a_qp_without_input_sensitivity_ignores_w_and_tau_ref() -> None:
    G, h = np.eye(2), np.array([1.0, 1.0])
    W, ref = np.ones((2, 2)), np.array([5.0, -5.0])
    for tau_bar in (np.array([3.0, 3.0]), np.array([0.5, 3.0])):
        plain = SafetyQP(2, 2, TAU_MAX, 1e6).solve(tau_bar, G, h, np.zeros(2))
        for w, r in ((W, ref), (None, ref), (W, None)):
            given = SafetyQP(2, 2, TAU_MAX, 1e6).solve(tau_bar, G, h, np.zeros(2), w, r)
            np.testing.assert_allclose(given.tau, plain.tau, atol=1e-9)
            assert given.mode == plain.mode == "qp"
        # the closed form: rows tau_j <= 1 and the box make the answer the componentwise minimum
        np.testing.assert_allclose(plain.tau, np.minimum(tau_bar, 1.0), atol=1e-6)
    # with sensitivity, a missing W or tau_ref means no sensitivity term either
    qp = SafetyQP(2, 2, TAU_MAX, 1e6, sensitivity=True)
    for w, r in ((None, ref), (W, None)):
        res = qp.solve(np.array([3.0, 3.0]), G, h, np.zeros(2), w, r)
        np.testing.assert_allclose(res.tau, [1.0, 1.0], atol=1e-6)


def test_the_nominal_shortcut_counts_the_sensitivity_term() -> None:
    """G tau_c <= h holds but G tau_c + W |tau_c - tau_ref| <= h does not: not the nominal answer;
    the answer satisfies the whole row (checked here, written out) within the solver's tolerance."""
    G, h = np.array([[1.0, 0.0]]), np.array([2.0])
    W, ref = np.array([[0.5, 0.5]]), np.array([-2.0, 2.0])
    tau_bar = np.array([1.0, 0.0])  # G tau = 1 <= 2, but 1 + 0.5 (3 + 2) = 3.5 > 2
    res = SafetyQP(2, 1, TAU_MAX, 1e6, sensitivity=True).solve(tau_bar, G, h, np.zeros(2), W, ref)
    assert res.mode == "qp"
    lhs = G @ res.tau + W @ np.abs(res.tau - ref)
    assert lhs[0] <= h[0] + 1e-6
    assert not np.allclose(res.tau, tau_bar)


@pytest.mark.parametrize("bad_h", [np.nan, -np.inf, np.inf])
def test_a_row_with_a_non_finite_bound_drops_out(bad_h: float) -> None:
    """Non-finite barrier rows drop out of the QP (module docstring): the answer is that of the
    QP without the row -- also when the bound is -inf, which no torque could satisfy."""
    G, h = np.array([[1.0, 0.0]]), np.array([1.0])
    tau_bar = np.array([5.0, 3.0])
    without = SafetyQP(2, 1, TAU_MAX, 1e6).solve(tau_bar, G, h, np.zeros(2))
    with_bad = SafetyQP(2, 2, TAU_MAX, 1e6).solve(tau_bar, np.vstack([G, [[0.0, 1.0]]]), np.array([1.0, bad_h]),
                                                 np.zeros(2))
    assert with_bad.mode == without.mode == "qp"
    np.testing.assert_allclose(with_bad.tau, without.tau, atol=1e-7)
    np.testing.assert_allclose(with_bad.tau, [1.0, 3.0], atol=1e-6)


@pytest.mark.parametrize("h0", [-1.0, 1.0])
def test_a_row_tau_cannot_influence_drops_out(h0: float) -> None:
    """g = 0 (here with a bound no torque satisfies, 0 <= -1) is no constraint on tau: dropped."""
    G = np.array([[1.0, 0.0]])
    tau_bar = np.array([5.0, 3.0])
    res = SafetyQP(2, 2, TAU_MAX, 1e6).solve(tau_bar, np.vstack([G, [[0.0, 0.0]]]), np.array([1.0, h0]), np.zeros(2))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [1.0, 3.0], atol=1e-6)


def test_the_hard_qp_keeps_this_steps_bounds_on_both_sides() -> None:
    """``lo, hi`` narrower than the box bind in the hard QP itself (mode qp, not a slack answer),
    on the lower and the upper side, and a later call with the whole box is not held by them."""
    qp = SafetyQP(2, 1, TAU_MAX, 1e6)
    G, h = np.array([[1.0, 0.0]]), np.array([1.0])
    # row tau1 <= 1 binds; the window binds tau2 from below, then from above
    res = qp.solve(np.array([5.0, -5.0]), G, h, np.zeros(2), lo=np.array([-10.0, -1.0]), hi=np.array([10.0, 10.0]))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [1.0, -1.0], atol=1e-6)
    res = qp.solve(np.array([5.0, 5.0]), G, h, np.zeros(2), lo=np.array([-10.0, -10.0]), hi=np.array([10.0, 2.0]))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [1.0, 2.0], atol=1e-6)
    res = qp.solve(np.array([5.0, 5.0]), G, h, np.zeros(2))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [1.0, 5.0], atol=1e-6)


def test_the_trace_holds_each_solver_calls_problem() -> None:
    """With ``trace`` a list, a solver call appends (tau_bar, G, h) of the hard problem: the rows
    scaled to unit norm (written out here), copies that later calls do not overwrite."""
    qp = SafetyQP(2, 2, TAU_MAX, 1e6)
    qp.trace = []
    G = np.array([[3.0, 4.0], [0.0, 2.0]])
    h = np.array([5.0, 1.0])
    tau_bar = np.array([4.0, 4.0])
    qp.solve(tau_bar, G, h, np.zeros(2))
    qp.solve(np.array([0.0, 0.0]), G, h, np.zeros(2))  # nominal: no solver call, no entry
    qp.solve(np.array([-9.0, 9.0]), 2.0 * G, h, np.zeros(2))
    assert len(qp.trace) == 2
    tb, Gt, ht = qp.trace[0]
    np.testing.assert_array_equal(tb, [4.0, 4.0])
    np.testing.assert_allclose(Gt, [[0.6, 0.8], [0.0, 1.0]], rtol=1e-15)
    np.testing.assert_allclose(ht, [1.0, 0.5], rtol=1e-15)
    tb2, _, ht2 = qp.trace[1]
    np.testing.assert_array_equal(tb2, [-9.0, 9.0])
    np.testing.assert_allclose(ht2, [0.5, 0.25], rtol=1e-15)
    tau_bar[:] = 0.0  # the entry is a copy of the caller's array
    np.testing.assert_array_equal(qp.trace[0][0], [4.0, 4.0])


@pytest.mark.parametrize("scale", [0.5, 0.25])
def test_a_priority_scale_below_one_is_used_as_given(scale: float) -> None:
    """w_k = max(10^(-(p_k - p_min) / priority_scale), min_weight) with a scale under 1 (the
    floor on the scale only guards against 0)."""
    qp = SafetyQP(2, 3, TAU_MAX, 1e6, priority_scale=scale, min_weight=1e-9)
    p = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(qp.weights(p), [10.0 ** (-(pk - 0.0) / scale) for pk in p], rtol=1e-12)


def test_the_solvers_print_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    """A controller solves every tick: PIQP's own progress output (verbose) must stay off, for the
    hard and the slack problem (captured at the file descriptor: PIQP prints from C++)."""
    qp = SafetyQP(2, 2, TAU_MAX, 1e6)
    res = qp.solve(np.array([3.0, 1.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-5.0, -5.0]), np.zeros(2))
    assert res.mode == "slack"  # both problems were solved
    out, err = capfd.readouterr()
    assert out == "" and err == ""
