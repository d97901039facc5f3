"""The tube certificate (agent.safety.tube) against a brute-force simulation of the true plant.

The plant is integrated with RK4 (several substeps per period, the torque held over T) for theta
at every box corner and at random interior points, theta_hat starting at random points of the
box, and references with random piecewise-constant accelerations changing only at ticks, within
v_max / a_max.  Every substep must satisfy |q - r| <= rho and |tau| <= tau_demand.  A certificate
with a term dropped must fail the same check on a scenario where that term matters.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agent.law.tracking import mhat2, tracking_step2
from agent.safety.tube import (ReferenceLimits, TrackingGains, TubeCertificate, box_terms, certify_tube,
                               choose_gains)
from plant.models import Planar2, PointMass

PAPER_BOX = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
PM_BOX = np.array([[1.3304, 3.6676], [-1.5349, 1.5349], [-2.7821, 2.7821]])  # corral generate --seed 15
TRUE_P2 = np.array([1.3, 0.06, 0.3])


def _reference_acc(rng: np.random.Generator, dr: np.ndarray, acc: np.ndarray, lim: ReferenceLimits, T: float,
                   mode: str) -> np.ndarray:
    """The next period's r'' (|r''| <= a_max, and |r'| <= v_max over the period: |r'| is convex in t)."""
    if mode == "bang":  # full acceleration along one axis, reversed at the speed limit
        if np.linalg.norm(dr + T * acc) > lim.v_max or not acc.any():
            ang = rng.uniform(0.0, 2.0 * math.pi)
            acc = lim.a_max * np.array([math.cos(ang), math.sin(ang)])
            if np.linalg.norm(dr + T * acc) > lim.v_max:
                acc = -lim.a_max * dr / np.linalg.norm(dr)
        return acc
    if rng.random() < 0.3:
        ang, mag = rng.uniform(0.0, 2.0 * math.pi), lim.a_max * math.sqrt(rng.random())
        acc = mag * np.array([math.cos(ang), math.sin(ang)])
    if np.linalg.norm(dr + T * acc) > lim.v_max:
        sp = np.linalg.norm(dr)
        acc = -min(lim.a_max, sp / T) * dr / sp
    return acc


def brute_force(model: Planar2 | PointMass, box: np.ndarray, gains: TrackingGains, lim: ReferenceLimits, T: float,
                ticks: int, thetas: np.ndarray, seed: int, substeps: int = 4) -> tuple[float, float]:
    """Largest |q - r| and |tau| over every RK4 substep of every trajectory (one per row of ``thetas``)."""
    rng = np.random.default_rng(seed)
    n = thetas.shape[0]
    tc = box.mean(axis=1)
    mh, bx = mhat2(model, tc), (box[:, 0].tolist(), box[:, 1].tolist())
    th_hat = [list(box[:, 0] + rng.random(3) * (box[:, 1] - box[:, 0])) for _ in range(n)]
    q = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0.0, 2.0 * math.pi, n)])
    dq = np.zeros((n, 2))
    r, dr, acc = q.copy(), np.zeros((n, 2)), np.zeros((n, 2))
    modes = ["bang" if i % 2 else "random" for i in range(n)]
    e_max = tau_top = 0.0
    h = T / substeps

    def f(z: np.ndarray, tau: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.hstack([z[:, 2:4], model.accel_batch(z[:, :2], z[:, 2:4], tau, thetas), z[:, 6:8], a])

    for _ in range(ticks):
        tau = np.empty((n, 2))
        for i in range(n):
            acc[i] = _reference_acc(rng, dr[i], acc[i], lim, T, modes[i])
            t1, t2, _, _, th_hat[i] = tracking_step2(model, q[i].tolist(), dq[i].tolist(), r[i].tolist(),
                                                     dr[i].tolist(), acc[i].tolist(), th_hat[i], mh, bx, gains, T)
            tau[i] = (t1, t2)
        tau_top = max(tau_top, float(np.max(np.linalg.norm(tau, axis=1))))
        z = np.hstack([q, dq, r, dr])
        for _ in range(substeps):
            k1 = f(z, tau, acc)
            k2 = f(z + h / 2 * k1, tau, acc)
            k3 = f(z + h / 2 * k2, tau, acc)
            k4 = f(z + h * k3, tau, acc)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            e_max = max(e_max, float(np.max(np.linalg.norm(z[:, :2] - z[:, 4:6], axis=1))))
        q, dq, r, dr = z[:, :2], z[:, 2:4], z[:, 4:6], z[:, 6:8]
    return e_max, tau_top


def thetas_of(box: np.ndarray, n_inner: int, seed: int) -> np.ndarray:
    corners = np.array(list(itertools.product(*box)))
    rng = np.random.default_rng(seed)
    inner = box[:, 0] + rng.random((n_inner, box.shape[0])) * (box[:, 1] - box[:, 0])
    return np.vstack([corners, inner])


def check(cert: TubeCertificate, e_max: float, tau_top: float) -> None:
    assert e_max <= cert.rho, (e_max, cert.rho)
    assert tau_top <= cert.tau_demand, (tau_top, cert.tau_demand)


PM_GAINS, PM_LIM = TrackingGains(20.0, 1.0), ReferenceLimits(1.0, 1.0)
P2_BOX = np.stack([TRUE_P2 * 0.95, TRUE_P2 * 1.05], axis=1)  # a box set-membership might shrink to
P2_GAINS, P2_LIM = TrackingGains(27.0, 1.333), ReferenceLimits(1.0, 1.0)


def test_pointmass_tube_holds() -> None:
    cert = certify_tube(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, PM_LIM, 0.01, 187.2)
    assert cert.ok, cert.reasons
    check(cert, *brute_force(PointMass(), PM_BOX, PM_GAINS, PM_LIM, 0.01, 300, thetas_of(PM_BOX, 8, 1), 2))


def test_planar2_tube_holds() -> None:
    cert = certify_tube(Planar2(), P2_BOX, P2_BOX.mean(axis=1), P2_GAINS, P2_LIM, 0.02, 60.0)
    assert cert.ok and cert.rho < 0.3, cert
    check(cert, *brute_force(Planar2(), P2_BOX, P2_GAINS, P2_LIM, 0.02, 200, thetas_of(P2_BOX, 8, 3), 4))


def test_dropping_the_disturbance_term_is_caught() -> None:
    """theta_hat != theta on the generator's pointmass box: without the Y theta~ term rho is far too small."""
    bad = certify_tube(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, PM_LIM, 0.01, 187.2, drop=("disturbance",))
    e_max, _ = brute_force(PointMass(), PM_BOX, PM_GAINS, PM_LIM, 0.01, 150, thetas_of(PM_BOX, 0, 1), 2)
    assert e_max > bad.rho, (e_max, bad.rho)


def test_dropping_the_zoh_term_is_caught() -> None:
    """A box of zero width (theta known): the only error source is the hold, and without it rho ~ 0."""
    box = np.stack([TRUE_P2, TRUE_P2], axis=1)
    gains, lim = TrackingGains(25.0, 3.0), ReferenceLimits(1.0, 2.0)
    good = certify_tube(Planar2(), box, TRUE_P2, gains, lim, 0.02, 60.0)
    bad = certify_tube(Planar2(), box, TRUE_P2, gains, lim, 0.02, 60.0, drop=("zoh",))
    e_max, tau_top = brute_force(Planar2(), box, gains, lim, 0.02, 150, TRUE_P2[None, :].repeat(4, 0), 5)
    assert good.ok
    check(good, e_max, tau_top)
    assert e_max > bad.rho, (e_max, bad.rho)


def test_paper_gain_unstable_at_the_corner_inertia_weighted_stable() -> None:
    """Section V's box corner (0.9, 0.2, 0.2), T = 0.02: the paper's K = 10 gives T K lambda_max(M^-1) = 2.86 > 2
    (the one-period map I - T K M^-1 of s diverges); k Mhat with k = 10 gives k T sup eig(M^-1 Mhat) = 0.67."""
    model, T = Planar2(), 0.02
    corner, tc = np.array([0.9, 0.2, 0.2]), PAPER_BOX.mean(axis=1)
    worst = max(np.max(np.linalg.eigvals(np.linalg.inv(model.M(np.array([0.0, q2]), corner))).real)
                for q2 in np.linspace(0.0, 2.0 * math.pi, 721))
    assert T * 10.0 * worst == pytest.approx(2.86, abs=0.01)
    q0 = np.array([0.0, 0.0])
    A_paper = np.eye(2) - T * 10.0 * np.linalg.inv(model.M(q0, corner))
    assert np.max(np.abs(np.linalg.eigvals(A_paper))) > 1.0
    s = np.array([1e-3, 1e-3])
    for _ in range(200):
        s = A_paper @ s
    assert np.linalg.norm(s) > 1.0  # diverged
    bt = box_terms(model, PAPER_BOX, tc)
    assert 10.0 * T * bt.gamma_hm == pytest.approx(0.667, abs=0.002)
    for th in itertools.product(*PAPER_BOX):
        for q2 in np.linspace(0.0, 2.0 * math.pi, 73):
            q = np.array([0.0, q2])
            A = np.eye(2) - T * 10.0 * np.linalg.solve(model.M(q, np.array(th)), model.M(q, tc))
            assert np.max(np.abs(np.linalg.eigvals(A))) < 1.0
    # on the narrow box the bound's own fixed point still converges just above 1/(T Gamma): only the
    # sampled-loop condition refuses it
    k_top = 1.0 / (T * box_terms(model, P2_BOX, P2_BOX.mean(axis=1)).gamma_hm)
    cert = certify_tube(model, P2_BOX, P2_BOX.mean(axis=1), TrackingGains(1.01 * k_top, 0.3), P2_LIM, T, 60.0)
    assert not cert.ok and cert.reasons[0].startswith("sampled loop not stable: k T sup eig(M^-1 Mhat)"), cert


def test_vertex_sups_against_dense_sampling() -> None:
    """The sups taken at c = cos q2 = +-1 and the box vertices bound a dense random sample of (q2, theta)."""
    model, box = Planar2(), PAPER_BOX
    tc = box.mean(axis=1)
    bt = box_terms(model, box, tc)
    rng = np.random.default_rng(0)
    for _ in range(800):
        q = np.array([0.0, rng.uniform(0, 2 * math.pi)])
        th = box[:, 0] + rng.random(3) * (box[:, 1] - box[:, 0])
        M, H = model.M(q, th), model.M(q, tc)
        em, ge = np.linalg.eigvalsh(M), np.sort(np.linalg.eigvals(np.linalg.solve(M, H)).real)
        assert bt.m_lo <= em[0] + 1e-12 and em[1] <= bt.m_hi + 1e-12
        assert bt.gamma_lo <= ge[0] + 1e-12 and ge[1] <= bt.gamma_hm + 1e-12
        dth = (rng.random(3) * 2 - 1) * (box[:, 1] - box[:, 0])
        assert np.linalg.norm(model.M(q, dth), 2) <= bt.n_mt + 1e-12
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        assert np.linalg.norm(np.array([[-u[1], -(u[0] + u[1])], [u[0], 0.0]]), 2) <= bt.n_n


def test_skew_symmetry_and_regressor() -> None:
    """M' - 2C is skew (finite differences of M along dq) and Y theta = M x + C y + G, which the bound relies on."""
    model = Planar2()
    rng = np.random.default_rng(1)
    for _ in range(50):
        q, dq, x, y = (rng.normal(size=2) for _ in range(4))
        th = PAPER_BOX[:, 0] + rng.random(3) * (PAPER_BOX[:, 1] - PAPER_BOX[:, 0])
        h = 1e-6
        Md = (model.M(q + h * dq, th) - model.M(q - h * dq, th)) / (2 * h)
        S = Md - 2.0 * model.C(q, dq, th)
        np.testing.assert_allclose(S + S.T, 0.0, atol=1e-8)
        np.testing.assert_allclose(model.regressor(q, dq, x, y) @ th,
                                   model.M(q, th) @ x + model.C(q, dq, th) @ y + model.G(q, th), atol=1e-12)


def test_certificate_is_honest() -> None:
    """No param_bounds: the loose box around the nominal mass reaches negative masses; a low tau_max; the
    Section V box at v = a = 1 (the bound does not converge there)."""
    theta0 = np.array([2.344, 0.0, 0.0])
    loose = np.stack([theta0 - 10.0 * np.abs(theta0) - 1.0, theta0 + 10.0 * np.abs(theta0) + 1.0], axis=1)
    c = certify_tube(PointMass(), loose, theta0, PM_GAINS, PM_LIM, 0.01, 187.2)
    assert not c.ok and "positive definite" in c.reasons[0]
    c = certify_tube(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, PM_LIM, 0.01, 20.0)
    assert not c.ok and "torque demand" in c.reasons[0]
    c = certify_tube(Planar2(), PAPER_BOX, PAPER_BOX.mean(axis=1), TrackingGains(10.0, 1.0), PM_LIM, 0.02, 60.0)
    assert not c.ok and "fixed point" in c.reasons[0]


def test_choose_gains_is_stable_and_certifies() -> None:
    model = Planar2()
    g = choose_gains(model, P2_BOX, 0.02, P2_LIM, 60.0)
    c = certify_tube(model, P2_BOX, P2_BOX.mean(axis=1), g, P2_LIM, 0.02, 60.0)
    assert c.ok and c.sampled_gain < 1.0
    for k in (0.5 * g.k, 0.9 * g.k):  # a grid neighbour is not better
        other = certify_tube(model, P2_BOX, P2_BOX.mean(axis=1), TrackingGains(k, g.lam), P2_LIM, 0.02, 60.0)
        assert other.rho >= c.rho * 0.999


@pytest.mark.slow
@pytest.mark.parametrize("T", [0.01, 0.02, 0.05])
def test_tube_sweep(T: float) -> None:
    for model, box, tau_max in ((Planar2(), P2_BOX, 60.0), (PointMass(), PM_BOX, 187.2)):
        for lim in (ReferenceLimits(0.5, 0.5), ReferenceLimits(1.0, 2.0)):
            g = choose_gains(model, box, T, lim, tau_max)
            cert = certify_tube(model, box, box.mean(axis=1), g, lim, T, tau_max)
            if not cert.ok:
                continue
            check(cert, *brute_force(model, box, g, lim, T, int(6.0 / T), thetas_of(box, 24, 7), 8, substeps=8))
