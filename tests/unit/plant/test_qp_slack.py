"""The slack QP's structure and the brake's edges, against an independent solve (cvxpy + Clarabel).

Written for mutants of ``plant.qp`` that survived ``tests/unit/plant/test_qp.py`` (docs/testing.md):
the reference below builds the documented problem from scratch -- unit rows of ``[G, W]``, one slack
per group of rows, the weights, the passivity row -- and never calls ``plant.qp``.
"""

from __future__ import annotations

import itertools
import warnings

import cvxpy as cp
import numpy as np
import piqp
import pytest

from plant.qp import SafetyQP

TM = 10.0


def ref_slack(tau_bar: np.ndarray, G: np.ndarray, h: np.ndarray, rho: float, groups: list[list[int]],
              weights: list[float], W: np.ndarray | None = None, ref: np.ndarray | None = None,
              brake: np.ndarray | None = None, dissipation: float = 0.0) -> np.ndarray:
    """min |tau - tau_bar|^2 + rho sum_g w_g (e_g^2 + e_g)  s.t.  unit rows of G tau + W |tau - ref|
    minus the slack of the row's group <= h (rows in no group: hard), |tau_j| <= TM, and with ``brake``
    b . tau >= min(dissipation |brake|, max over the box of b . tau), b = brake / |brake|."""
    d = tau_bar.size
    rows = G if W is None else np.hstack([G, W])
    n = np.linalg.norm(rows, axis=1)
    tau, e = cp.Variable(d), cp.Variable(len(groups), nonneg=True)
    lhs = G @ tau if W is None else G @ tau + W @ cp.abs(tau - ref)
    slack_of = [sum(e[g] for g, rows_g in enumerate(groups) if k in rows_g) for k in range(h.size)]
    cons = [lhs[k] / n[k] - slack_of[k] <= h[k] / n[k] for k in range(h.size)] + [tau <= TM, tau >= -TM]
    if brake is not None:
        b = brake / np.linalg.norm(brake)
        cons.append(b @ tau >= min(dissipation * np.linalg.norm(brake), TM * np.abs(b).sum()))
    obj = cp.sum_squares(tau - tau_bar) + rho * sum(w * (cp.square(e[g]) + e[g]) for g, w in enumerate(weights))
    cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11,
                                             tol_feas=1e-11)
    return np.asarray(tau.value)


def box_max(G: np.ndarray, W: np.ndarray | None, ref: np.ndarray | None) -> np.ndarray:
    """Largest value of each row over the box, by brute force over its vertices (convex in tau)."""
    verts = np.array(list(itertools.product([-TM, TM], repeat=G.shape[1])))
    vals = verts @ G.T if W is None else verts @ G.T + np.abs(verts - ref) @ W.T
    return vals.max(axis=0)


# -- weights --------------------------------------------------------------------------------------

def test_weights_are_the_documented_formula_and_non_finite_is_least_urgent() -> None:
    qp = SafetyQP(2, 1, TM, 1e6, priority_scale=2.0, min_weight=1e-3)
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = rng.uniform(-5.0, 8.0, size=6)
        np.testing.assert_allclose(qp.weights(p), np.maximum(10.0 ** (-(p - p.min()) / 2.0), 1e-3), rtol=1e-12)
    # a NaN or infinite priority is no urgency at all: the smallest weight, the others unchanged
    np.testing.assert_allclose(qp.weights(np.array([1.0, np.nan, np.inf, 3.0])), [1.0, 1e-3, 1e-3, 0.1])
    np.testing.assert_array_equal(qp.weights(np.array([np.inf, np.nan])), [1e-3, 1e-3])


def test_weights_of_extreme_priorities_warn_nothing() -> None:
    """Priorities spanning the float range (1.5e308 next to -1.5e308) overflow the
    difference; that must not show up as a RuntimeWarning in the control loop's log."""
    qp = SafetyQP(2, 1, TM, 1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w = qp.weights(np.array([-1.5e308, 1.5e308, 0.0]))  # the difference overflows
    np.testing.assert_array_equal(w, [1.0, 1e-3, 1e-3])


# -- which rows get which slack -----------------------------------------------------------------

# row 0 cannot be violated in the box (0.5 tau2 <= 100); rows 1 and 2 conflict (tau1 <= -5, tau1 >= 1)
G3 = np.array([[0.0, 0.5], [1.0, 0.0], [-1.0, 0.0]])
H3 = np.array([100.0, -5.0, -1.0])


@pytest.mark.parametrize("least", [np.inf, np.nan])
def test_a_violable_row_of_no_urgency_keeps_its_slack(least: float) -> None:
    """Bug found by mutation testing (fixed): a violable row whose priority is +inf or NaN tied with
    the rows that cannot be violated, and lost its slack to one of them -- it was held exactly and
    the urgent row was relaxed instead.  Now the urgent row 1 holds (weight 1 against 1e-3)."""
    qp = SafetyQP(2, 3, TM, 1e6)
    res = qp.solve(np.zeros(2), G3, H3, np.zeros(2), priority=np.array([0.0, 1.0, least]))
    ref = ref_slack(np.zeros(2), G3[1:], H3[1:], 1e6, [[0], [1]], [1.0, 1e-3])
    assert res.mode == "slack" and res.relaxed == 1
    np.testing.assert_allclose(res.tau, ref, atol=1e-5)
    assert res.tau[0] == pytest.approx(-5.0, abs=1e-5)
    # both violable rows of no urgency: equal (smallest) weights, the conflict is split
    res = qp.solve(np.zeros(2), G3, H3, np.zeros(2), priority=np.array([0.0, least, least]))
    np.testing.assert_allclose(res.tau, ref_slack(np.zeros(2), G3[1:], H3[1:], 1e6, [[0], [1]], [1e-3, 1e-3]),
                               atol=1e-5)


def test_without_priorities_the_most_violated_rows_get_their_own_slack() -> None:
    """slack_rows = 1, three violable rows violated by 5, 1 and 0.5 at the nominal torque: the first
    keeps its own slack, the other two share one (weight 1) -- so row 3 slips for free while row 2
    is relaxed (the documented price of the shared tail)."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    h = np.array([-5.0, -1.0, -0.5])
    qp = SafetyQP(2, 3, TM, 1e6, slack_rows=1)
    res = qp.solve(np.zeros(2), G, h, np.zeros(2))
    ref = ref_slack(np.zeros(2), G, h, 1e6, [[0], [1, 2]], [1.0, 1.0])
    assert res.mode == "slack"
    np.testing.assert_allclose(res.tau, ref, atol=1e-3)  # PIQP: ~1e-4 on tau2 at rho = 1e6
    assert abs(res.tau[1]) < 1e-3  # row 3 (tau2 <= -0.5) is not held: it shares the large slack


def _tail_case(rng: np.random.Generator) -> tuple:
    G = rng.normal(size=(5, 2))
    W = np.abs(rng.normal(scale=0.5, size=(5, 2)))
    ref = rng.uniform(-TM, TM, size=2)
    tau_bar = rng.normal(scale=8.0, size=2)
    h = G @ tau_bar + W @ np.abs(tau_bar - ref) - rng.uniform(-1.0, 6.0, size=5)
    return G, W, ref, tau_bar, h


def test_random_sensitivity_slack_qps_agree_with_cvxpy() -> None:
    """Rows G tau + W |tau - tau_ref| <= h: each violable row its own slack (equal weights), the rows
    chosen by their violation at the clipped nominal torque when they outnumber the slacks
    (slack_rows = 2); the rest share one."""
    rng = np.random.default_rng(11)
    checked = 0
    for slack_rows in (16, 2):
        qp = SafetyQP(2, 5, TM, 1e4, sensitivity=True, slack_rows=slack_rows)
        for _ in range(25):
            G, W, ref, tau_bar, h = _tail_case(rng)
            res = qp.solve(tau_bar, G, h, np.zeros(2), W, ref)
            if res.mode != "slack":
                continue
            can = np.flatnonzero(box_max(G, W, ref) > h + 1e-9)
            n = np.linalg.norm(np.hstack([G, W]), axis=1)
            tau_c = np.clip(tau_bar, -TM, TM)
            viol = (G @ tau_c + W @ np.abs(tau_c - ref) - h) / n
            ranked = can[np.argsort(-viol[can], kind="stable")]
            own, tail = ranked[:slack_rows], ranked[slack_rows:]
            groups = [[int(k)] for k in own] + ([[int(k) for k in tail]] if tail.size else [])
            expect = ref_slack(tau_bar, G, h, 1e4, groups, [1.0] * len(groups), W, ref)
            np.testing.assert_allclose(res.tau, expect, atol=2e-4 * (1.0 + np.abs(expect).max()))
            # the reported largest relaxation: of the unit rows, with the W term, at the returned torque
            lhs = (G @ res.tau + W @ np.abs(res.tau - ref) - h) / n
            assert res.slack == pytest.approx(max(float(lhs.max()), 0.0), abs=1e-9)
            checked += 1
    assert checked >= 15


def test_a_failed_hard_solve_with_no_violable_row_still_gives_the_slack_answer() -> None:
    """A NaN row drops out; if the hard solver then fails (stood in for here), the slack QP has no
    slack to give and returns the box minimiser, the clipped nominal torque."""

    class Failing:
        result = piqp.DenseSolver().result

        def update(self, **_: object) -> None:
            pass

        def solve(self) -> object:
            return piqp.PIQP_MAX_ITER_REACHED

    qp = SafetyQP(2, 1, TM, 1e6)
    qp.hard = Failing()
    res = qp.solve(np.array([30.0, -3.0]), np.array([[np.nan, 1.0]]), np.array([1.0]), np.zeros(2))
    assert res.mode == "slack" and res.relaxed == 0
    np.testing.assert_allclose(res.tau, [10.0, -3.0], atol=1e-6)


# -- the passivity row --------------------------------------------------------------------------

# tau1 <= -5 against tau1 >= 1: the slack answer has tau1 = -2, so the direction of b matters
G2 = np.array([[1.0, 0.0], [-1.0, 0.0]])
H2 = np.array([-5.0, -1.0])


@pytest.mark.parametrize("brake", [[np.nan, -10.0], [np.inf, -10.0], [-np.inf, -10.0], [0.0, -1e13], [0.0, -1e-3]])
def test_the_passivity_row_uses_the_brakes_finite_direction(brake: list) -> None:
    """Non-finite brake entries count as zero; only the direction matters, at any magnitude."""
    qp = SafetyQP(2, 2, TM, 1e6)
    tau_bar = np.array([0.0, 30.0])
    res = qp.solve(tau_bar, G2, H2, brake=np.array(brake))
    expect = ref_slack(tau_bar, G2, H2, 1e6, [[0], [1]], [1.0, 1.0], brake=np.array([0.0, -10.0]))
    assert res.mode == "slack"
    np.testing.assert_allclose(res.tau, expect, atol=1e-5)
    np.testing.assert_allclose(res.tau, [-2.0, 0.0], atol=1e-5)


@pytest.mark.parametrize("brake", [np.array([3.0, -4.0]), np.array([0.3, -0.4]), np.array([30.0, -40.0])])
def test_dissipation_asks_for_the_brakes_power_up_to_what_the_box_allows(brake: np.ndarray) -> None:
    """dissipation = 1: b . tau >= |brake| (b = brake/|brake|), capped at the box's best."""
    qp = SafetyQP(2, 2, TM, 1e6, dissipation=1.0)
    tau_bar = np.array([0.0, 30.0])
    res = qp.solve(tau_bar, G2, H2, brake=brake)
    expect = ref_slack(tau_bar, G2, H2, 1e6, [[0], [1]], [1.0, 1.0], brake=brake, dissipation=1.0)
    assert res.mode == "slack"
    np.testing.assert_allclose(res.tau, expect, atol=1e-5)
    b = brake / np.linalg.norm(brake)
    assert float(b @ res.tau) >= min(np.linalg.norm(brake), TM * np.abs(b).sum()) - 1e-6


# -- the brake ------------------------------------------------------------------------------------

@pytest.mark.parametrize(("lo", "hi", "expect"), [
    (-30.0, 30.0, [-10.0, 10.0]),   # bounds wider than the box: the box still holds
    (-30.0, -30.0, [-10.0, -10.0]),  # both below the box: its lower edge
    (30.0, 30.0, [10.0, 10.0]),     # both above: its upper edge
    (-3.0, 2.0, [-3.0, 2.0]),       # within the box: the bounds
])
def test_the_brake_stays_in_the_actuator_box_whatever_the_bounds(lo: float, hi: float, expect: list) -> None:
    """A non-finite nominal torque goes straight to the brake, clipped to lo, hi within the box."""
    qp = SafetyQP(2, 1, TM, 1e6)
    res = qp.solve(np.array([np.nan, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.array([-50.0, 50.0]),
                   lo=np.full(2, lo), hi=np.full(2, hi))
    assert res.mode == "brake" and res.status == "non_finite"
    np.testing.assert_array_equal(res.tau, expect)


@pytest.mark.parametrize("x1", [-50.0, 50.0])
def test_a_solved_answer_outside_the_bounds_is_not_trusted(x1: float) -> None:
    """PIQP says SOLVED but hands back a torque beyond the box (stood in for here): the answer is
    not clipped and passed on as the QP's, the slack QP decides instead."""

    class OutOfBox:
        result = piqp.DenseSolver().result

        def __init__(self) -> None:
            self.result = type("R", (), {"x": np.array([x1, 0.0]), "info": type("I", (), {"run_time": 0.0})()})()

        def update(self, **_: object) -> None:
            pass

        def solve(self) -> object:
            return piqp.PIQP_SOLVED

    qp = SafetyQP(2, 1, TM, 1e6)
    qp.hard = OutOfBox()
    G, h = np.array([[0.0, 1.0]]), np.array([1.0])  # tau2 <= 1: the fake answer satisfies the row
    res = qp.solve(np.array([0.0, 5.0]), G, h, np.zeros(2))
    assert res.mode == "slack"
    np.testing.assert_allclose(res.tau, [0.0, 1.0], atol=1e-5)  # the true minimiser: project onto the row


def test_the_slack_qp_keeps_this_steps_bounds() -> None:
    """lo, hi narrower than the box (a slew window) bind the slack QP too, also at its lower edge."""
    qp = SafetyQP(2, 2, TM, 1e6)
    lo, hi = np.array([-1.5, -3.0]), np.array([4.0, 3.0])
    res = qp.solve(np.array([0.0, 30.0]), G2, H2, np.zeros(2), lo=lo, hi=hi)
    assert res.mode == "slack"
    np.testing.assert_allclose(res.tau, [-1.5, 3.0], atol=1e-5)  # tau1 would be -2 without the window
    assert res.relaxed == 2 and res.slack == pytest.approx(3.5, abs=1e-6)


def test_a_hard_answer_on_the_lower_edge_of_the_box_is_the_qps() -> None:
    """Mirror of test_box_is_part_of_the_qp: tau1 + tau2 >= -12 with tau_bar = (-100, -40) has its
    minimiser at (-10, -2), on the box's lower edge; the hard QP's answer is accepted as it is."""
    qp = SafetyQP(2, 1, TM, 1e6)
    res = qp.solve(np.array([-100.0, -40.0]), np.array([[-1.0, -1.0]]), np.array([12.0]), np.zeros(2))
    assert res.mode == "qp"
    np.testing.assert_allclose(res.tau, [-10.0, -2.0], atol=1e-6)


def test_minus_infinity_is_the_most_urgent_priority() -> None:
    qp = SafetyQP(2, 3, TM, 1e6)
    res = qp.solve(np.zeros(2), G3, H3, np.zeros(2), priority=np.array([0.0, 1.0, -np.inf]))
    assert res.mode == "slack" and res.relaxed == 1
    assert res.tau[0] == pytest.approx(1.0, abs=1e-5)  # row 2 (tau1 >= 1) holds, row 1 gives way


def test_small_relaxations_are_counted() -> None:
    """tau1 <= -0.1 against tau1 >= 0.1: both rows relaxed by 0.1."""
    qp = SafetyQP(2, 2, TM, 1e6)
    res = qp.solve(np.array([0.0, 3.0]), G2, np.array([-0.1, -0.1]), np.zeros(2))
    assert res.mode == "slack" and res.relaxed == 2
    np.testing.assert_allclose(res.tau, [0.0, 3.0], atol=1e-6)
    assert res.slack == pytest.approx(0.1, abs=1e-6)


def test_the_brake_after_two_failed_solves_reports_both_run_times() -> None:
    class Failed:
        def __init__(self, run_time: float) -> None:
            self.result = type("R", (), {"x": np.zeros(3), "info": type("I", (), {"run_time": run_time})()})()

        def update(self, **_: object) -> None:
            pass

        def solve(self) -> object:
            return piqp.PIQP_NUMERICS

    qp = SafetyQP(2, 1, TM, 1e6)
    qp.hard, qp.soft = Failed(2e-6), Failed(3e-6)
    res = qp.solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.array([1.0, 2.0]))
    assert res.mode == "brake" and res.status == "numerics/numerics"
    assert res.solve_ns == 5000


def test_rows_are_judged_violable_one_by_one_in_a_one_sided_window() -> None:
    """With lo, hi = (1, 4) on tau1, the row -tau1 <= -5 is largest (-1) at tau1 = 1, yet above its
    bound: violable.  Ten such rows and tau1 <= 0.5: every row gets a slack; the answer is the
    window's edge tau1 = 4 (10 (2 (5 - t) + 1) = 2 (t - 0.5) + 1 has t = 5 beyond it)."""
    G = np.vstack([np.tile([[-1.0, 0.0]], (10, 1)), [[1.0, 0.0]]])
    h = np.concatenate([np.full(10, -5.0), [0.5]])
    qp = SafetyQP(2, 11, TM, 1e6)
    res = qp.solve(np.array([0.0, 2.0]), G, h, np.zeros(2), lo=np.array([1.0, -TM]), hi=np.array([4.0, TM]))
    assert res.mode == "slack" and res.relaxed == 11
    np.testing.assert_allclose(res.tau, [4.0, 2.0], atol=1e-5)
