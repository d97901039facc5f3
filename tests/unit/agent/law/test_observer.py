"""Observer (53) and its quantified bound (54), against a known disturbance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.safety.uncertainty import DisturbanceObserver, GPResidual, parameter_grid, worst_case_bound
from plant.models import Planar2


@pytest.mark.parametrize("amp, omega, offset", [(2.0, 0.5, 1.0), (0.5, 3.0, -4.0), (5.0, 0.1, 0.0)])
def test_observer_error_within_lemma3_bound(amp: float, omega: float, offset: float) -> None:
    """psi' = f + g.tau + Delta(t); Delta_hat must satisfy |eps| <= (|eps0| - l/k1) e^{-k1 t} + l/k1."""
    k1, dt = 5.0, 1e-3
    l = amp * omega  # Lipschitz constant of Delta(t) = offset + amp sin(omega t)
    obs = DisturbanceObserver(1, k1, eps0=abs(offset) + amp, l_delta=l)
    psi = np.array([0.3])
    g = np.array([[0.7, -0.2]])
    worst_excess = -np.inf
    eps0 = None
    for k in range(int(8.0 / dt)):
        t = k * dt
        delta = offset + amp * math.sin(omega * t)
        dhat, n_t = obs.estimate(psi, t)
        eps = delta - dhat[0]
        if eps0 is None:
            eps0 = abs(eps)
        bound = (eps0 - l / k1) * math.exp(-k1 * t) + l / k1
        worst_excess = max(worst_excess, abs(eps) - bound * 1.02 - 5 * dt * (l + abs(delta)))
        assert abs(eps) <= n_t + 5 * dt * (l + abs(delta)) + 1e-9  # N(t) dominates the error
        tau = np.array([math.cos(t), 2.0])
        f = np.array([0.1 * t])
        obs.update(f, g, tau, dhat, dt)
        psi = psi + dt * (f + g @ tau + delta)
    assert worst_excess <= 0.0


def test_worst_case_bound_dominates_true_error() -> None:
    """R-CBF: the bound over the parameter grid covers the true model error at any torque in the box."""
    model = Planar2()
    rng = np.random.default_rng(1)
    bounds = np.array([[1.0, 1.5], [0.0, 0.2], [0.25, 0.6]])
    grid = parameter_grid(bounds)
    nominal = np.array([1.1, 0.1, 0.5])
    true = np.array([1.3, 0.06, 0.3])  # a grid point's neighbourhood, inside the box
    for _ in range(200):
        q, dq = rng.normal(size=2) * 10, rng.normal(size=2)
        c = rng.normal(size=(3, 2))
        minv_n, h_n = model.minv_h(q, dq, nominal)
        bound = worst_case_bound(model, q, dq, c, minv_n, h_n, grid, tau_max=20.0)
        tau = rng.uniform(-20, 20, size=2)
        minv_t, h_t = model.minv_h(q, dq, true)
        err = c @ (minv_t @ (tau - h_t) - minv_n @ (tau - h_n))
        # the grid is not the continuum, so allow the interpolation gap of a 3-point grid
        assert np.all(np.abs(err) <= 1.25 * bound + 1e-9)


def test_gp_learns_a_constant_residual() -> None:
    gp = GPResidual(2, window=40, lengthscale=2.0, noise=1e-3, beta=2.0)
    rng = np.random.default_rng(0)
    true_resid = np.array([0.4, -0.7])
    dq = np.zeros(2)
    for _ in range(60):
        q = rng.normal(size=2)
        tau = rng.normal(size=2)
        acc_nom = rng.normal(size=2)
        gp.remember(q, dq, tau, acc_nom)
        dq_next = dq + 0.01 * (acc_nom + true_resid)
        gp.observe(q, dq_next, 0.01, Planar2(), np.ones(3))
        dq = dq_next
    mean, std, jac = gp.predict(np.concatenate([rng.normal(size=2), dq, rng.normal(size=2)]), 2)
    np.testing.assert_allclose(mean, true_resid, atol=1e-2)
    assert std < 0.5
    assert np.abs(jac).max() < 0.05  # a constant residual does not depend on the torque


def test_gp_jacobian_matches_finite_differences() -> None:
    gp = GPResidual(2, window=30, lengthscale=1.5, noise=1e-2, beta=2.0)
    rng = np.random.default_rng(5)
    gp.Z = [rng.normal(size=6) for _ in range(30)]
    gp.R = [np.array([np.sin(z[4]) + 0.3 * z[5], z[4] * z[5]]) for z in gp.Z]
    z = rng.normal(size=6) * 0.5
    _, _, jac = gp.predict(z, 2)
    h = 1e-6
    for j in range(2):
        e = np.zeros(6)
        e[4 + j] = h
        fd = (gp.predict(z + e, 2)[0] - gp.predict(z - e, 2)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("t, eps0, l_delta, k1", [(0.0, 10.0, 2.0, 5.0), (0.3, 10.0, 2.0, 5.0), (4.0, 3.0, 0.5, 0.7),
                                                  (1.5, 0.0, 1.0, 2.0)])
def test_the_bound_is_n_t_of_lemma_3(t: float, eps0: float, l_delta: float, k1: float) -> None:
    """N(t) = eps0 e^{-k1 t} + l / k1 (54)-(55), written out; whatever psi is."""
    obs = DisturbanceObserver(2, k1, eps0=eps0, l_delta=l_delta)
    obs.estimate(np.array([1.0, -2.0]), 0.0)
    _, n_t = obs.estimate(np.array([0.5, 3.0]), t)
    assert n_t == pytest.approx(eps0 * math.exp(-k1 * t) + l_delta / k1, rel=1e-14)


def test_the_observer_starts_at_zero_and_its_first_estimate_is_zero() -> None:
    """Before any estimate the state is one zero per row; eta then starts at k1 psi(0), so that
    Delta_hat(0) = 0 (the class docstring), and moves by (53) from there."""
    obs = DisturbanceObserver(3, 4.0, eps0=1.0, l_delta=1.0)
    np.testing.assert_array_equal(obs.eta, np.zeros(3))
    psi0 = np.array([0.5, -1.0, 2.0])
    dhat, _ = obs.estimate(psi0, 0.0)
    np.testing.assert_array_equal(dhat, np.zeros(3))
    f, g, tau, dt = np.array([0.1, 0.2, 0.3]), np.ones((3, 2)), np.array([1.0, -0.5]), 0.01
    obs.update(f, g, tau, dhat, dt)
    psi1 = psi0 + 0.1
    dhat1, _ = obs.estimate(psi1, dt)
    np.testing.assert_allclose(dhat1, 4.0 * psi1 - (4.0 * psi0 + dt * 4.0 * (f + g @ tau)), rtol=1e-12)


@pytest.mark.parametrize("points", [2, 3, 4])
def test_the_parameter_grid_is_every_combination_of_evenly_spaced_values_from_lo_to_hi(points: int) -> None:
    bounds = np.array([[1.0, 1.5], [-0.2, 0.2], [0.25, 0.6]])
    grid = parameter_grid(bounds, points)
    assert grid.shape == (points**3, 3)
    axes = [[lo + (hi - lo) * i / (points - 1) for i in range(points)] for lo, hi in bounds]
    want = {(a, b, c) for a in axes[0] for b in axes[1] for c in axes[2]}
    got = {tuple(row) for row in grid}
    assert len(got) == points**3
    for row in got:  # each row is one combination (to rounding of the spacing)
        assert min(max(abs(x - y) for x, y in zip(row, w)) for w in want) < 1e-12


def test_the_gp_keeps_each_residual_with_its_own_input() -> None:
    """The window drops the oldest (input, residual) pair together: the residual of the interval
    from step i is (dq_{i+1} - dq_i) / dt - acc_nom_i, paired with z_i = [q_i, dq_i, tau_i]."""
    gp = GPResidual(2, window=4, lengthscale=1.5, noise=1e-2, beta=2.0)
    model, th, dt = Planar2(), np.array([1.2, 0.1, 0.4]), 0.01
    states = [(np.full(2, float(i)), np.array([0.1 * i * i, -0.05 * i]), np.array([float(i), 1.0]),
               np.array([0.3 * i, 1.0 - i])) for i in range(8)]
    for q, dq, tau, acc in states:
        gp.observe(q, dq, dt, model, th)
        gp.remember(q, dq, tau, acc)
    # 7 intervals observed (0-1 ... 6-7), the newest 4 kept: those starting at steps 3..6
    for (z, r), i in zip(zip(gp.Z, gp.R), range(3, 7)):
        q, dq, tau, acc = states[i]
        np.testing.assert_array_equal(z, np.concatenate([q, dq, tau]))
        np.testing.assert_allclose(r, (states[i + 1][1] - dq) / dt - acc, rtol=1e-12)
    assert len(gp.Z) == len(gp.R) == 4
