"""The paper's printed conditions: each bullet of issue 5, numerically and analytically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from corral.design import paper
from corral.design.core import leader_residual
from plant.graph import build_graph
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"
RNG = np.random.default_rng(11)


def _spd(n: int) -> np.ndarray:
    G = RNG.standard_normal((n, n))
    return G @ G.T + 0.1 * np.eye(n)


@pytest.fixture(scope="module")
def graph():
    sc = load_scenario(PAPER)
    return sc, build_graph(sc)


def test_gamma_bar_block_11_analytic() -> None:
    """w = [0; v]: w'(Z1 A' + A Z1 + 2 Z1) w = 2 w'Z1 w > 0 for every Z1 > 0."""
    for m in (1, 3, 10):
        A = paper.block_A(m)
        for _ in range(5):
            Z1 = _spd(2 * m)
            v = RNG.standard_normal(m)
            w = np.concatenate([np.zeros(m), v])
            q = w @ (Z1 @ A.T + A @ Z1 + 2 * Z1) @ w
            assert q == pytest.approx(2 * w @ Z1 @ w) and q > 0


def test_gamma_bar_infeasible() -> None:
    assert not paper.gamma_bar(8, 0.275, 0.5).feasible
    assert not paper.gamma_bar(2, 0.0, 0.1, m=2).feasible


def test_pi_bar_infeasible_for_every_delay_and_class_count() -> None:
    """The obstruction (the (1,1) block phi^2 P6 + phi^4/4 P7 > 0) does not depend on phi or X."""
    for X, phi in ((1, 0.05), (8, 0.5), (3, 2.0)):
        check = paper.pi_bar(X, 0.275, phi, 0.52, 0.86)
        assert not check.feasible and "(1,1) block" in check.reason


def test_theta_bar_kernel_vector_analytic(graph) -> None:
    """For singular L_1a, [x; x] with x = [u; 0], L_1a u = 0: the project's Schur form of Theta-bar
    (the matrix its LMI constrains) satisfies z'Mz = gamma x'P2 x + phi |P3^-1/2 (Q1 + Q2) x|^2 >= 0
    for any P, Q -- so Theta-bar < 0 is infeasible."""
    sc, g = graph
    m, X, gam, phi = g.m, len(g.L1_classes), 0.275, 0.5
    for L in g.L1_classes:
        assert np.linalg.matrix_rank(L) < m  # every class of Section V is singular
        u = np.linalg.svd(L)[2][-1]
        assert np.allclose(L @ u, 0)
        x = np.concatenate([u, np.zeros(m)])
        P1, P2, P3 = _spd(2 * m), _spd(2 * m), _spd(2 * m)
        Q1, Q2 = RNG.standard_normal((2 * m, 2 * m)), RNG.standard_normal((2 * m, 2 * m))
        M = paper.theta_bar_schur(L, 0.52, 0.86, X, gam, phi, P1, P2, P3, Q1, Q2)
        # the Schur complement's quadratic form in [x; x; w] minimised over w: w = (P3/phi)^-1 (Q1 + Q2)' ... ;
        # along [x; x; w*] with w* = phi P3^-1 (Q1 + Q2) x it equals the closed form above
        w = phi * np.linalg.solve(P3, (Q1 + Q2) @ x)
        z = np.concatenate([x, x, w])
        expected = gam * x @ P2 @ x + phi * (Q1 + Q2) @ x @ np.linalg.solve(P3, (Q1 + Q2) @ x)
        assert z @ M @ z == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert z @ M @ z >= 0


def test_theta_bar_infeasible_iff_singular(graph) -> None:
    sc, g = graph
    X = len(g.L1_classes)
    sub, idx = paper.reduced_class(g.L1_classes[0])
    assert np.linalg.matrix_rank(sub) < sub.shape[0]
    # the reduced coordinate span is invariant under L_1a (so infeasible reduced => infeasible full)
    L = g.L1_classes[0]
    others = [i for i in range(g.m) if i not in idx]
    assert np.allclose(L[np.ix_(others, idx)], 0) and np.allclose(L[np.ix_(idx, others)], 0)
    assert not paper.theta_bar(sub, 0.52, 0.86, X, 0.275, 0.5).feasible
    assert not paper.theta_bar(sub, 0.52, 0.86, X, 0.275, 0.5, literal=True).feasible
    # control: the same LMI is feasible for a nonsingular class and small gains
    assert paper.theta_bar(np.eye(1), 0.2, 0.3, 1, 0.275, 0.5).feasible


def test_w_substitution_loses_structure(graph) -> None:
    sc, g = graph
    L = g.L1_classes[0]
    m = g.m
    Z2 = _spd(2 * m)
    res, _, _ = paper.w_structure_residual(RNG.standard_normal((2 * m, 2 * m)), Z2, L)
    assert res > 0.5
    # a structured W = B_a Z2 is recognised exactly, with its gains
    res, s, lam = paper.w_structure_residual(paper.block_B(L, 0.52, 0.86) @ Z2, Z2, L)
    assert res < 1e-10 and s == pytest.approx(0.52) and lam == pytest.approx(0.86)
    # B_a is singular, a generic W Z2^-1 is not
    assert np.linalg.matrix_rank(paper.block_B(L, 0.52, 0.86)) < 2 * m
    assert not paper.w_structure(g.L1_classes).feasible


def test_exogenous_input_leaves_a_residual(graph) -> None:
    """With leaders on a circle (22) from E(0) = 0 does not converge to 0; with H scaled, the residual scales."""
    sc, g = graph
    r = leader_residual(sc, g, 0.3, 0.3, t_end=120.0, dt=0.02)
    assert r["sup_H"] > 0 and r["residual"] > 1e-4
    # ISS: the residual is of the order of the linear gain (sigma lambda)^-1 |L1^-2 H|
    m = g.m
    Wc = np.linalg.solve(g.L1, g.L2)
    hv = Wc @ np.ones(g.n) * r["sup_H"]
    static = np.linalg.norm(np.linalg.solve(g.L1, np.linalg.solve(g.L1, hv))) / (0.3 * 0.3)
    assert 0.5 * static < r["residual"] < 2.0 * static
