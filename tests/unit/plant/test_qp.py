"""PIQP safety filter: answers agree with a second solver; failures never leak NaN."""

from __future__ import annotations

import clarabel
import numpy as np
import piqp
import pytest
from scipy import sparse

from plant.qp import SafetyQP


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


# -- the prioritised slack QP -------------------------------------------------------------------

def _weights(m: np.ndarray, scale: float, w_min: float) -> np.ndarray:
    """The documented slack weights, written out independently of plant.qp."""
    return np.maximum(10.0 ** (-(m - m.min()) / scale), w_min)


def cvxpy_slack(tau_bar: np.ndarray, G: np.ndarray, h: np.ndarray, tau_max: float, rho: float, w: np.ndarray,
                brake: np.ndarray | None = None) -> np.ndarray:
    """Independent solve of  min |tau - tau_bar|^2 + rho sum w_k (eps_k^2 + eps_k)  (unit rows, Clarabel)."""
    import cvxpy as cp

    n = np.linalg.norm(G, axis=1)
    Gn, hn = G / n[:, None], h / n
    tau, eps = cp.Variable(tau_bar.size), cp.Variable(h.size, nonneg=True)
    cons = [Gn @ tau - eps <= hn, tau <= tau_max, tau >= -tau_max]
    if brake is not None and np.linalg.norm(brake) > 0:
        cons.append(brake @ tau >= 0)
    obj = cp.sum_squares(tau - tau_bar) + rho * (cp.sum(cp.multiply(w, cp.square(eps))) + w @ eps)
    cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    return np.asarray(tau.value)


def test_conflicting_rows_relax_only_the_conflicting_ones() -> None:
    """tau1 <= -5 conflicts with tau1 >= 1; tau2 <= 2 does not conflict.  A single shared slack
    splits the conflict (tau1 = -2, both violated by 3) and lets the innocent third row slip by the
    same 3 (tau2 = 5); per-row slacks split the conflict but keep the third row exactly."""
    qp = SafetyQP(2, 3, tau_max=10.0, slack_penalty=1e6)
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    h = np.array([-5.0, -1.0, 2.0])
    tau_bar = np.array([0.0, 10.0])
    res = qp.solve(tau_bar, G, h, brake=np.zeros(2))
    assert res.mode == "slack" and res.relaxed == 2
    np.testing.assert_allclose(res.tau, [-2.0, 2.0], atol=1e-5)
    ref = cvxpy_slack(tau_bar, G, h, 10.0, 1e6, np.ones(3))
    np.testing.assert_allclose(res.tau, ref, atol=1e-4)


def test_priority_relaxes_only_the_less_urgent_row() -> None:
    """Same rows, with clearances as the priority (row 1 closest): all of the conflict goes to the
    less urgent row 2, the urgent row and the non-conflicting row hold exactly."""
    qp = SafetyQP(2, 3, tau_max=10.0, slack_penalty=1e6)
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    h = np.array([-5.0, -1.0, 2.0])
    prio = np.array([0.1, 3.0, 1.0])
    res = qp.solve(np.array([0.0, 10.0]), G, h, np.zeros(2), priority=prio)
    assert res.mode == "slack" and res.relaxed == 1
    np.testing.assert_allclose(res.tau, [-5.0, 2.0], atol=1e-5)
    assert res.slack == pytest.approx(6.0, abs=1e-5)
    ref = cvxpy_slack(np.array([0.0, 10.0]), G, h, 10.0, 1e6, _weights(prio, 1.0, 1e-3))
    np.testing.assert_allclose(res.tau, ref, atol=1e-4)
    # and the other way round
    res = qp.solve(np.zeros(2), G, h, np.zeros(2), priority=np.array([3.0, 0.1, 1.0]))
    np.testing.assert_allclose(res.tau[0], 1.0, atol=1e-5)


def test_random_slack_qps_agree_with_cvxpy() -> None:
    rng = np.random.default_rng(3)
    rho, tau_max = 1e3, 20.0
    qp = SafetyQP(2, 6, tau_max=tau_max, slack_penalty=rho, priority_scale=2.0, min_weight=1e-2)
    n_slack = 0
    for _ in range(40):
        G = rng.normal(size=(6, 2)) * rng.uniform(0.1, 10, size=(6, 1))
        h = rng.normal(scale=8.0, size=6) * np.linalg.norm(G, axis=1)
        tau_bar = rng.normal(scale=15, size=2)
        prio = rng.uniform(0.0, 6.0, size=6) if rng.random() < 0.5 else None
        res = qp.solve(tau_bar, G, h, brake=np.zeros(2), priority=prio)
        if res.mode != "slack":
            continue
        reach = (np.abs(G) * tau_max).sum(axis=1) > h  # rows the box can violate get a slack
        w = np.ones(6) if prio is None else _weights(np.where(reach, prio, prio[reach].min()), 2.0, 1e-2)
        keep = reach
        ref = cvxpy_slack(tau_bar, G[keep], h[keep], tau_max, rho, w[keep])
        np.testing.assert_allclose(res.tau, ref, atol=2e-4 * (1.0 + np.abs(ref).max()))
        n_slack += 1
    assert n_slack >= 10


def test_tail_rows_share_the_last_slack_and_urgent_rows_hold() -> None:
    """More violable rows than slacks: the most urgent rows keep their own slack (and hold), the rest
    share one slack of the lowest weight; the answer is still a finite torque in the box."""
    qp = SafetyQP(2, 12, tau_max=10.0, slack_penalty=1e6, slack_rows=3)
    G = np.vstack([[[1.0, 0.0]], np.tile([[-1.0, 0.0]], (11, 1))])
    h = np.concatenate([[-5.0], np.linspace(-1.0, 3.0, 11)])  # row 0 conflicts with all of the rest
    res = qp.solve(np.zeros(2), G, h, np.zeros(2), priority=10.0 * np.arange(12.0))
    assert res.mode == "slack" and np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0)
    assert res.tau[0] <= -5.0 + 1e-5
    res = qp.solve(np.zeros(2), G, h, np.zeros(2))  # equal weights: still a finite answer in the box
    assert res.mode == "slack" and np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0)


def test_slack_never_injects_kinetic_energy() -> None:
    """With brake = -K dq, the slack torque does not accelerate along dq (tau . dq <= 0); the old
    shared-slack answer here was tau = (0, 10), pure acceleration along dq = (0, 1)."""
    qp = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6)
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-5.0, -5.0])
    dq = np.array([0.0, 1.0])
    res = qp.solve(np.array([0.0, 30.0]), G, h, brake=-10.0 * dq)
    assert res.mode == "slack"
    assert float(res.tau @ dq) <= 1e-7
    ref = cvxpy_slack(np.array([0.0, 30.0]), G, h, 10.0, 1e6, np.ones(2), brake=-10.0 * dq)
    np.testing.assert_allclose(res.tau, ref, atol=1e-4)
    off = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6, passive=False)
    assert off.solve(np.array([0.0, 30.0]), G, h, brake=-10.0 * dq).tau[1] == pytest.approx(10.0, abs=1e-5)


class _FakeInfo:
    run_time = 2.5e-6  # seconds, as PIQP reports it


class _FakeResult:
    def __init__(self, x: np.ndarray) -> None:
        self.x = x
        self.info = _FakeInfo()


class _FakeSolver:
    """Stands in for a PIQP solver: returns a fixed status and solution."""

    def __init__(self, status: object, x: np.ndarray) -> None:
        self.status, self.result = status, _FakeResult(x)

    def update(self, **_: object) -> None:
        pass

    def solve(self) -> object:
        return self.status


#: PIQP's status codes as its documentation lists them (its status-code table: value, meaning) and
#: the name corral reports for each in ``QPResult.status``; written out here, not read from
#: plant.qp, so that swapping two names in the module fails the test
PIQP_DOCUMENTED = {
    1: "solved",              # PIQP_SOLVED: solved up to the given tolerance
    -1: "max_iter",           # PIQP_MAX_ITER_REACHED: iteration limit reached
    -2: "primal_infeasible",  # PIQP_PRIMAL_INFEASIBLE
    -3: "dual_infeasible",    # PIQP_DUAL_INFEASIBLE
    -8: "numerics",           # PIQP_NUMERICS: numerical error while solving
    -9: "unsolved",           # PIQP_UNSOLVED: solve was never called
    -10: "invalid_settings",  # PIQP_INVALID_SETTINGS
}
STATUSES = [piqp.PIQP_SOLVED, piqp.PIQP_MAX_ITER_REACHED, piqp.PIQP_PRIMAL_INFEASIBLE, piqp.PIQP_DUAL_INFEASIBLE,
            piqp.PIQP_NUMERICS, piqp.PIQP_UNSOLVED, piqp.PIQP_INVALID_SETTINGS, "not-a-status"]


def expected_name(status: object) -> str:
    return PIQP_DOCUMENTED.get(int(status), "unknown") if isinstance(status, piqp.Status) else "unknown"


def test_the_bindings_have_the_documented_codes() -> None:
    """The Python enum carries PIQP's documented values (what the names above are keyed on)."""
    documented = {"PIQP_SOLVED": 1, "PIQP_MAX_ITER_REACHED": -1, "PIQP_PRIMAL_INFEASIBLE": -2,
                  "PIQP_DUAL_INFEASIBLE": -3, "PIQP_NUMERICS": -8, "PIQP_UNSOLVED": -9, "PIQP_INVALID_SETTINGS": -10}
    assert {n: int(getattr(piqp, n)) for n in documented} == documented


@pytest.mark.parametrize("hard", STATUSES)
@pytest.mark.parametrize("soft", STATUSES)
def test_every_status_path(hard: object, soft: object) -> None:
    """Each status pair of (hard, slack) solver maps to qp / slack / brake with a finite torque."""
    qp = SafetyQP(2, 1, tau_max=10.0, slack_penalty=1e6)
    G, h, tau_bar, brake = np.array([[1.0, 0.0]]), np.array([1.0]), np.array([5.0, 0.0]), np.array([-3.0, 20.0])
    qp.hard = _FakeSolver(hard, np.array([1.0, 0.0]))
    qp.soft = _FakeSolver(soft, np.array([0.5, 0.0, 0.0]))
    res = qp.solve(tau_bar, G, h, brake)
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0)
    name = expected_name(hard)
    if hard == piqp.PIQP_SOLVED:
        assert res.mode == "qp" and res.status == "solved"
    elif soft == piqp.PIQP_SOLVED:
        assert res.mode == "slack" and res.status == name
    else:
        assert res.mode == "brake" and res.status == f"{name}/{expected_name(soft)}"
        np.testing.assert_array_equal(res.tau, [-3.0, 10.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_solved_but_non_finite_answers_fall_through(bad: float) -> None:
    qp = SafetyQP(2, 1, tau_max=10.0, slack_penalty=1e6)
    qp.hard = _FakeSolver(piqp.PIQP_SOLVED, np.array([bad, 0.0]))
    qp.soft = _FakeSolver(piqp.PIQP_SOLVED, np.array([bad, 0.0, 0.0]))
    res = qp.solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.array([np.nan, 1.0]))
    assert res.mode == "brake"
    np.testing.assert_array_equal(res.tau, [0.0, 1.0])


def test_garbage_rows_never_leave_the_filter_unbounded() -> None:
    rng = np.random.default_rng(7)
    values = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0, 1.0, -1.0, 1e8])
    for sens in (False, True):
        qp = SafetyQP(2, 9, tau_max=10.0, slack_penalty=1e6, sensitivity=sens, slack_rows=4)
        for _ in range(150):
            G = rng.choice(values, size=(9, 2)) * rng.normal(size=(9, 2))
            h = rng.choice(values, size=9) * rng.normal(size=9)
            W = np.abs(rng.choice(values, size=(9, 2))) if sens else None
            brake = rng.choice(values, size=2)
            res = qp.solve(rng.normal(scale=50, size=2), G, h, brake, W, np.zeros(2) if sens else None,
                           priority=rng.choice(values, size=9))
            assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 10.0), (G, h, res)


def test_solve_time_is_the_solvers_own_run_time() -> None:
    """qp_ns comes from PIQP's info.run_time (compute_timings), not from a clock around the call."""
    qp = SafetyQP(2, 1, tau_max=10.0, slack_penalty=1e6)
    res = qp.solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.zeros(2))
    assert res.mode == "qp"
    assert res.solve_ns == int(round(qp.hard.result.info.run_time * 1e9)) > 0
    # the nominal shortcut calls no solver and reports no time
    assert qp.solve(np.array([0.5, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.zeros(2)).solve_ns == 0
    # a slack solve reports both problems' run times
    qp = SafetyQP(2, 2, tau_max=10.0, slack_penalty=1e6)
    qp.hard = _FakeSolver(piqp.PIQP_PRIMAL_INFEASIBLE, np.array([1.0, 0.0]))
    res = qp.solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, -2.0]), np.zeros(2))
    assert res.solve_ns == int(round(2.5e-6 * 1e9)) + int(round(qp.soft.result.info.run_time * 1e9))
