"""Independent cross-checks of the certificate on the paper scenario.

Spectral roots (Chebyshev collocation of the generator) for constant delays,
the closed-form modal boundary for uniform delays, Lambert W for the scalar
loop, and direct simulation of (22) with H = 0 under the scenario's
time-varying delays.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from corral.design.delays import delay_bounds
from corral.design.lmi import certify
from corral.design.search import max_product
from corral.design.simulate import delay_grid, simulate_delayed, simulate_error_system
from corral.design.spectral import lambert_rightmost, rightmost_root
from netem.schedule import DelaySchedule
from plant.graph import build_graph
from wire.expr import Expr
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def paper():
    sc = load_scenario(PAPER)
    g = build_graph(sc)
    b = delay_bounds(sc)
    # a certified normalised delay bound: 0.8 x the uniform constant-delay boundary (one LMI solve;
    # the bisection for the largest one is in the slow test below)
    c_star = 0.8 * _uniform_boundary(g.L1)
    assert certify(g.L1_classes, c_star, b.gamma).feasible, "certificate more than 20 % conservative"
    scheds = [DelaySchedule(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.seed, i) for i, dc in enumerate(sc.delay_class)]
    return sc, g, b, c_star, scheds


def test_spectral_matches_lambert() -> None:
    for kT in (0.3, 1.0, 1.5, 1.65, 2.5):
        s = rightmost_root([np.array([[-1.0]])], [kT], N=32)
        assert s == pytest.approx(lambert_rightmost(1.0, kT), abs=1e-8)
        assert (s.real < 0) == (kT < math.pi / 2)


def _uniform_boundary(L: np.ndarray) -> float:
    """x' = -L x(t - tau): stable iff tau |mu| < pi/2 - |arg mu| for every eigenvalue mu."""
    mu = np.linalg.eigvals(L)
    return float(min((math.pi / 2 - abs(np.angle(z))) / abs(z) for z in mu))


def test_spectral_uniform_boundary_matches_modal_closed_form(paper) -> None:
    _, g, _, _, _ = paper
    c_modal = _uniform_boundary(g.L1)
    A = [-L for L in g.L1_classes]
    X = len(A)
    assert rightmost_root(A, [0.98 * c_modal] * X, N=24).real < 0
    assert rightmost_root(A, [1.02 * c_modal] * X, N=24).real > 0


def test_certified_implies_spectral_stability(paper) -> None:
    """Certified c* => every constant delay vector in [0, c*]^X has all roots in the open LHP."""
    _, g, _, c_star, _ = paper
    A = [-L for L in g.L1_classes]
    X = len(A)
    rng = np.random.default_rng(7)
    vectors = [np.full(X, c_star)] + [rng.uniform(0.0, c_star, X) for _ in range(2)]
    vectors += [np.where(rng.random(X) < 0.5, c_star, 0.0)]
    for taus in vectors:
        assert rightmost_root(A, list(taus), N=16).real < 0
    # and the certificate stays below the uniform-delay stability boundary (conservative, not wrong)
    assert 0 < c_star < _uniform_boundary(g.L1)


def test_simulator_against_closed_form() -> None:
    """x' = -k x(t - T), constant T: decays for kT < pi/2, grows for kT > pi/2."""
    dt = 0.005
    delays = np.full((int(round(40 / dt)) + 1, 1), 1.0)
    L = [np.array([[1.0]])]
    assert simulate_delayed(L, 1.3, delays, dt, np.ones((1, 1))).growth() < 0.2
    assert simulate_delayed(L, 1.8, delays, dt, np.ones((1, 1))).growth() > 5.0


def test_certified_gains_converge_in_simulation(paper) -> None:
    """sigma = lambda = 0.95 c*/phi is certified; (22) with H = 0 must converge under the scenario's delays."""
    sc, g, b, c_star, scheds = paper
    k = 0.95 * c_star / b.phi
    assert certify(g.L1_classes, k * b.phi, b.gamma).feasible  # below the certified bound c*: certified
    dt, t_end = 0.01, 80.0
    delays = delay_grid(scheds, t_end, dt)
    rng = np.random.default_rng(3)
    e0, v0 = rng.standard_normal((g.m, 2)), rng.standard_normal((g.m, 2))
    res = simulate_error_system(g.L1_classes, k, k, delays, dt, e0, v0)
    assert res.growth(0.1) < 1e-3


def test_diverging_gain_is_never_certified(paper) -> None:
    """Find a gain whose simulation diverges under the scenario's delays; it must not be certified."""
    sc, g, b, c_star, scheds = paper
    dt, t_end = 0.01, 30.0
    delays = delay_grid(scheds, t_end, dt)
    x0 = np.random.default_rng(5).standard_normal((g.m, 1))
    diverging = None
    for factor in (1.25, 1.6, 2.0, 3.0, 4.0):
        k = factor * c_star / b.phi
        if simulate_delayed(g.L1_classes, k, delays, dt, x0).growth(0.1) > 10.0:
            diverging = k
            break
    assert diverging is not None, "no diverging gain found"
    assert diverging * b.phi > c_star
    assert not certify(g.L1_classes, diverging * b.phi, b.gamma).feasible


@pytest.mark.slow
def test_largest_certified_product_is_below_every_boundary(paper) -> None:
    """c* by bisection: certified, below the spectral and the simulated divergence boundaries."""
    sc, g, b, _, scheds = paper
    c_star, _, _ = max_product(g.L1_classes, b.gamma, rtol=5e-3)
    assert certify(g.L1_classes, c_star, b.gamma).feasible
    assert c_star < _uniform_boundary(g.L1)
    delays = delay_grid(scheds, 60.0, 0.005)
    x0 = np.random.default_rng(5).standard_normal((g.m, 1))
    assert simulate_delayed(g.L1_classes, c_star / b.phi, delays, 0.005, x0).growth(0.1) < 1e-2


def test_paper_gains_cannot_be_certified_from_phi_gamma(paper) -> None:
    """Constant delays T_a = phi satisfy 0 <= T_a <= phi, |T_a'| <= gamma; if lambda = 0.86 is unstable for
    them (spectrum), no (phi, gamma)-based certificate may accept it, and ours does not."""
    sc, g, b, _, _ = paper
    lam = sc.control.lam
    A = [-lam * L for L in g.L1_classes]
    unstable = rightmost_root(A, [b.phi] * len(A), N=20).real > 0
    assert unstable == (lam * b.phi > _uniform_boundary(g.L1))
    if unstable:
        assert not certify(g.L1_classes, lam * b.phi, b.gamma).feasible
