"""agent.safety.uncertainty (R-CBF rows, the worst-case bound, the input sensitivity, the GP) and the small
pieces around it, each against a computation written here from its definition: M, C, G of the
model (not its fused minv_h_many), brute force over the torque box, the textbook GP posterior
(Rasmussen & Williams, Alg. 2.1), the closed form of N(t) (54)-(55)."""

from __future__ import annotations

import functools
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from agent.law.controller import FollowerController
from agent.safety.uncertainty import GPResidual, input_sensitivity, parameter_grid, robust_rows, worst_case_bound
from agent.setup import follower_specs
from plant.barriers import robust_term
from plant.models import make_model
from wire.scenario import load_scenario

BOX = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
NOM = np.array([1.0, 0.1, 0.5])


def accel(model, q, dq, theta, tau):  # noqa: ANN001, ANN201
    """ddq = M^{-1} (tau - C dq - G), from the model's matrices."""
    return np.linalg.solve(model.M(q, theta), tau - model.C(q, dq, theta) @ dq - model.G(q, theta))


def case(kind: str, seed: int):  # noqa: ANN201
    rng = np.random.default_rng(seed)
    model = make_model(kind)
    q, dq = rng.uniform(-2, 2, 2), rng.uniform(-1, 1, 2)
    c = rng.normal(size=(3, 2))
    box = BOX if kind == "planar2" else np.array([[0.8, 1.6], [-0.5, 0.5], [-0.3, 0.3]])
    nom = NOM if kind == "planar2" else np.array([1.0, 0.1, -0.1])
    minv_nom = np.linalg.inv(model.M(q, nom))
    h_nom = model.C(q, dq, nom) @ dq + model.G(q, nom)
    return rng, model, q, dq, c, box, nom, minv_nom, h_nom


@pytest.mark.parametrize("kind", ["planar2", "pointmass"])
def test_robust_rows_are_the_barrier_condition_of_each_grid_model(kind: str) -> None:
    """Row (theta, k) . tau - rhs = psi'_theta(tau) - u_k, where psi' changes from the nominal one by
    c_k (ddq_theta(tau) - ddq_nom(tau))."""
    rng, model, q, dq, c, box, nom, minv_nom, h_nom = case(kind, 1)
    grid = parameter_grid(box, 2)
    f_nom, u = rng.normal(size=3), rng.normal(size=3)
    G, rhs = robust_rows(model, q, dq, c, f_nom, u, minv_nom, h_nom, grid)
    assert G.shape == (len(grid) * 3, 2) and rhs.shape == (len(grid) * 3,)
    for _ in range(5):
        tau = rng.uniform(-20, 20, 2)
        psi_nom = f_nom + c @ minv_nom @ tau  # the nominal psi' = f + g tau
        for i, th in enumerate(grid):
            psi = psi_nom + c @ (accel(model, q, dq, th, tau) - accel(model, q, dq, nom, tau))
            np.testing.assert_allclose(G[3 * i:3 * i + 3] @ tau - rhs[3 * i:3 * i + 3], psi - u, atol=1e-9)


@pytest.mark.parametrize("kind", ["planar2", "pointmass"])
def test_worst_case_bound_is_the_sup_over_grid_and_torque_box(kind: str) -> None:
    """Delta is affine in tau: its sup over the box is at a vertex; brute force over the vertices."""
    _, model, q, dq, c, box, nom, minv_nom, h_nom = case(kind, 2)
    grid, tau_max = parameter_grid(box, 3), 7.0
    want = np.zeros(3)
    for th in grid:
        for v in itertools.product([-tau_max, tau_max], repeat=2):
            tau = np.array(v)
            want = np.maximum(want, np.abs(c @ (accel(model, q, dq, th, tau) - accel(model, q, dq, nom, tau))))
    np.testing.assert_allclose(worst_case_bound(model, q, dq, c, minv_nom, h_nom, grid, tau_max), want, rtol=1e-10)


def test_input_sensitivity_is_the_largest_torque_derivative_of_delta() -> None:
    """W_kj = max over the grid of |d Delta_k / d tau_j|, by central differences of Delta(tau)."""
    _, model, q, dq, c, box, nom, minv_nom, _ = case("planar2", 3)
    grid = parameter_grid(box, 3)
    W = input_sensitivity(model, q, dq, c, minv_nom, grid)
    want = np.zeros((3, 2))
    tau0, e = np.array([1.0, -2.0]), 1e-3
    for th in grid:
        for j in range(2):
            step = np.eye(2)[j] * e
            delta = [c @ (accel(model, q, dq, th, tau0 + s) - accel(model, q, dq, nom, tau0 + s)) for s in (step, -step)]
            want[:, j] = np.maximum(want[:, j], np.abs(delta[0] - delta[1]) / (2 * e))
    np.testing.assert_allclose(W, want, rtol=1e-6, atol=1e-12)


def test_the_regressor_is_linear_in_the_parameters_for_both_models() -> None:
    """Y(q, dq, x, y) theta = M x + C y + G (9), for any theta (Property 3)."""
    rng = np.random.default_rng(4)
    for kind in ("planar2", "pointmass"):
        model = make_model(kind)
        for _ in range(10):
            q, dq, x, y = (rng.normal(size=2) for _ in range(4))
            th = rng.uniform(0.5, 2.0, 3)
            want = model.M(q, th) @ x + model.C(q, dq, th) @ y + model.G(q, th)
            np.testing.assert_allclose(model.regressor(q, dq, x, y) @ th, want, atol=1e-12)
            many = model.minv_h_many(q, dq, th[None, :])
            np.testing.assert_allclose(many[0][0], np.linalg.inv(model.M(q, th)), atol=1e-12)
            np.testing.assert_allclose(many[1][0], model.C(q, dq, th) @ dq + model.G(q, th), atol=1e-12)
            tau = rng.normal(size=2)
            np.testing.assert_allclose(model.accel_batch(q[None], dq[None], tau[None], th[None])[0],
                                       accel(model, q, dq, th, tau), atol=1e-12)


# -- the GP ------------------------------------------------------------------------------------

def textbook_gp(Z: np.ndarray, R: np.ndarray, z: np.ndarray, ell: float, noise: float) -> tuple[np.ndarray, float]:
    """Posterior mean and sd with standardised inputs, normalised outputs, SE kernel of unit variance."""
    mu, sd = Z.mean(0), Z.std(0)
    Zs, zs = (Z - mu) / sd, (z - mu) / sd
    rm, rs = R.mean(0), R.std(0)
    K = np.exp(-0.5 * ((Zs[:, None] - Zs[None]) ** 2).sum(-1) / ell**2) + noise * np.eye(len(Z))
    k = np.exp(-0.5 * ((Zs - zs) ** 2).sum(-1) / ell**2)
    mean = rm + rs * (k @ np.linalg.solve(K, (R - rm) / rs))
    var = 1.0 - k @ np.linalg.solve(K, k)
    return mean, math.sqrt(max(var, 0.0)) * rs.max()


def test_gp_posterior_is_the_textbook_one() -> None:
    rng = np.random.default_rng(6)
    gp = GPResidual(2, window=25, lengthscale=1.5, noise=1e-2, beta=2.0)
    gp.Z = [rng.normal(size=6) for _ in range(25)]
    gp.R = [np.array([np.sin(z[0]) + z[4], 0.5 * z[1] * z[5] + 3.0]) for z in gp.Z]
    for z in [rng.normal(size=6) * 0.7 for _ in range(5)] + [gp.Z[3]]:
        mean, sd, _ = gp.predict(z, 2)
        want_mean, want_sd = textbook_gp(np.array(gp.Z), np.array(gp.R), z, 1.5, 1e-2)
        np.testing.assert_allclose(mean, want_mean, rtol=1e-4, atol=1e-6)
        assert sd == pytest.approx(want_sd, rel=1e-3, abs=1e-6)


def test_gp_needs_two_points_and_keeps_the_newest_window() -> None:
    gp = GPResidual(2, window=4, lengthscale=1.5, noise=1e-2, beta=2.0)
    mean, sd, jac = gp.predict(np.zeros(6), 2)
    assert mean.shape == (2,) and jac.shape == (2, 2) and sd >= 100.0  # no data: no information
    model, th = make_model("pointmass"), np.array([1.0, 0.0, 0.0])
    zs = []
    for i in range(7):
        q, dq, tau = np.full(2, float(i)), np.full(2, 0.1 * i), np.full(2, -float(i))
        gp.observe(q, dq, 0.01, model, th)
        gp.remember(q, dq, tau, np.zeros(2))
        zs.append(np.concatenate([q, dq, tau]))
        if i == 2:  # two residuals: the posterior, not the prior
            assert gp.predict(zs[0], 2)[1] < 100.0
    assert len(gp.Z) == 4
    np.testing.assert_array_equal(np.array(gp.Z), np.array(zs[2:6]))  # the newest four, oldest first


# -- N(t) and the controller's history ------------------------------------------------------------

def test_robust_term_is_the_closed_form_of_lemma_3() -> None:
    for t, eps0, ld, k1 in [(0.0, 10.0, 2.0, 5.0), (0.3, 10.0, 2.0, 5.0), (4.0, 3.0, 0.5, 0.7)]:
        assert robust_term(t, eps0, ld, k1) == pytest.approx(eps0 * math.exp(-k1 * t) + ld / k1, rel=1e-15)


CROSSING = Path(__file__).resolve().parents[3] / "data" / "crossing.toml"


@functools.cache
def crossing_spec():  # noqa: ANN201
    return follower_specs(load_scenario(CROSSING), only=0)[0]


def test_hold_history_copies_the_last_known_state_over_the_skipped_ticks() -> None:
    ctrl = FollowerController(crossing_spec())
    ctrl.hist[:] = np.arange(ctrl.hist.size, dtype=float).reshape(ctrl.hist.shape)
    row5, row9 = ctrl.hist[5].copy(), ctrl.hist[9].copy()
    ctrl.hold_history(5, 9)
    for s in (6, 7, 8):
        np.testing.assert_array_equal(ctrl.hist[s], row5)
    np.testing.assert_array_equal(ctrl.hist[9], row9)  # tick k itself is the caller's to write
    np.testing.assert_array_equal(ctrl.hist[5], row5)


