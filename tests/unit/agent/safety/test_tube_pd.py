"""The PD tube certificate (agent.safety.tube_pd) against a brute-force simulation of the true plant.

The plant is integrated with RK4 (several substeps per period, the torque held over T) for theta at
every box corner and at random interior points, theta_hat starting at random points of the box and
evolving by the law, and references with random piecewise-constant accelerations changing only at
ticks, within v_max / a_max.  Every substep must satisfy |q - r| <= rho and every torque
|tau| <= tau_demand.  A certificate with a term dropped must fail the same check where that term matters.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agent.law.tracking_pd import mhat2, tracking_step2
from agent.safety.tube import ReferenceLimits, TrackingGains, TubeCertificate
from agent.safety.tube_pd import certify_tube_pd, choose_gains_pd, mode_rate, pd_terms
from plant.models import Planar2, PointMass

PAPER_BOX = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
TRUE_P2 = np.array([1.3, 0.06, 0.3])
P2_BOX = np.stack([TRUE_P2 * 0.95, TRUE_P2 * 1.05], axis=1)
P2_WIDE = np.stack([TRUE_P2 * 0.8, TRUE_P2 * 1.2], axis=1)
PM_BOX = np.array([[0.5, 1.5], [-0.5, 0.5], [-0.5, 0.5]])  # m = 1 +- 50 %, a constant force box


def _reference_acc(rng: np.random.Generator, dr: np.ndarray, acc: np.ndarray, lim: ReferenceLimits, T: float,
                   mode: str) -> np.ndarray:
    """The next period's r'' (|r''| <= a_max, and |r'| <= v_max over the period: |r'| is convex in t)."""
    if mode == "bang":  # full acceleration along one direction, reversed at the speed limit
        if np.linalg.norm(dr + T * acc) > lim.v_max or not acc.any() or rng.random() < 0.05:
            ang = rng.uniform(0.0, 2.0 * math.pi)
            acc = lim.a_max * np.array([math.cos(ang), math.sin(ang)])
            if np.linalg.norm(dr + T * acc) > lim.v_max:
                acc = -lim.a_max * dr / np.linalg.norm(dr)
        return acc
    if mode == "flip":  # the largest jump of r'' at every tick
        acc = -acc if acc.any() else lim.a_max * np.array([1.0, 0.0])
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
    q[: min(n, 4), 1] = 0.0  # start some arms stretched (cos q2 = 1: the lightest inertia)
    dq = np.zeros((n, 2))
    r, dr, acc = q.copy(), np.zeros((n, 2)), np.zeros((n, 2))
    modes = [("bang", "random", "flip")[i % 3] for i in range(n)]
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


LIM1 = ReferenceLimits(1.0, 1.0)
PM_GAINS = TrackingGains(8.75, 5.83)  # certified for PM_BOX, T = 0.02, v = a = 1, tau_max = 60
P2_GAINS = TrackingGains(41.3, 19.1)  # certified for P2_BOX, T = 0.02, v = a = 1


def test_pointmass_tube_holds() -> None:
    cert = certify_tube_pd(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, LIM1, 0.02, 60.0)
    assert cert.ok, cert.reasons
    check(cert, *brute_force(PointMass(), PM_BOX, PM_GAINS, LIM1, 0.02, 150, thetas_of(PM_BOX, 6, 1), 2))


def test_planar2_tube_holds() -> None:
    cert = certify_tube_pd(Planar2(), P2_BOX, P2_BOX.mean(axis=1), P2_GAINS, LIM1, 0.02, 60.0)
    assert cert.ok and cert.rho < 0.05, cert
    check(cert, *brute_force(Planar2(), P2_BOX, P2_GAINS, LIM1, 0.02, 150, thetas_of(P2_BOX, 4, 3), 4))


def test_planar2_wide_box_long_period() -> None:
    """+-20 % box, T = 0.02 at v = a = 0.5, and the +-5 % box at T = 0.05 (the hold matters most)."""
    for box, T, lim in ((P2_WIDE, 0.02, ReferenceLimits(0.5, 0.5)), (P2_BOX, 0.05, ReferenceLimits(0.5, 0.5))):
        g = choose_gains_pd(Planar2(), box, T, lim, 60.0)
        cert = certify_tube_pd(Planar2(), box, box.mean(axis=1), g, lim, T, 60.0)
        assert cert.ok, cert
        check(cert, *brute_force(Planar2(), box, g, lim, T, int(2.0 / T), thetas_of(box, 2, 5), 6))


def test_dropping_the_disturbance_term_is_caught() -> None:
    """theta_hat != theta on the pointmass box: without the theta~ part of D the tube shrinks to nothing."""
    bad = certify_tube_pd(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, LIM1, 0.02, 60.0, drop=("disturbance",))
    e_max, _ = brute_force(PointMass(), PM_BOX, PM_GAINS, LIM1, 0.02, 100, thetas_of(PM_BOX, 0, 1), 2)
    assert bad.ok and e_max > bad.rho, (e_max, bad.rho)


def test_dropping_the_zoh_term_is_caught() -> None:
    """theta known (zero-width box): (a) the hold of the feedforward is the only error source, and a continuous-time
    certificate says rho ~ 0; (b) with k_d T gamma_hi > 2 the continuous-time certificate still says ok, while the
    held loop diverges (and the sound certificate refuses)."""
    box = np.stack([TRUE_P2, TRUE_P2], axis=1)
    gains, T = TrackingGains(20.0, 6.0), 0.05
    good = certify_tube_pd(Planar2(), box, TRUE_P2, gains, LIM1, T, 60.0)
    bad = certify_tube_pd(Planar2(), box, TRUE_P2, gains, LIM1, T, 60.0, drop=("zoh",))
    e_max, tau_top = brute_force(Planar2(), box, gains, LIM1, T, 80, TRUE_P2[None, :].repeat(6, 0), 5)
    assert good.ok and bad.ok
    check(good, e_max, tau_top)
    assert e_max > bad.rho, (e_max, bad.rho)
    fast = TrackingGains(2.4 / (T * 1.0), 3.0)  # gamma_hi = 1 here: k_d T gamma_hi = 2.4
    bad = certify_tube_pd(Planar2(), box, TRUE_P2, fast, LIM1, T, 1e9, drop=("zoh",))
    assert bad.ok and not certify_tube_pd(Planar2(), box, TRUE_P2, fast, LIM1, T, 1e9).ok
    e_max, _ = brute_force(Planar2(), box, fast, LIM1, T, 60, TRUE_P2[None, :].repeat(2, 0), 6)
    assert not e_max <= bad.rho  # diverged (possibly to nan)


def _one_period(tau: float, g: float, kd: float, kp: float) -> tuple[np.ndarray, np.ndarray]:
    """The held loop of one mode b' = -g (kd b_0 + kp a_0) + f over tau: (A, B) with x(tau) = A x_0 + B f."""
    A = np.array([[1 - tau * tau / 2 * g * kp, tau - tau * tau / 2 * g * kd], [-tau * g * kp, 1 - tau * g * kd]])
    return A, np.array([tau * tau / 2, tau])


def test_mode_rate_against_the_one_period_map() -> None:
    """The certified decay c holds for the scalar one-period maps at dense (tau, g) samples, and it is nearly the
    best: the enclosure costs < 25 % of the rate; k_d T g > 2 is refused (spectral radius > 1); the input's
    share obeys the Minkowski bound sqrt(W(A x + B f)) <= sqrt((1 - c tau) W(x)) + beta(tau) |f|."""
    kd, kp, T, g_lo, g_hi = 15.0, 120.0, 0.02, 0.588, 3.336
    eps = 0.5 * math.sqrt(kp * g_lo)
    c = mode_rate(kd, kp, eps, T, g_lo, g_hi)
    assert c > 0.0
    worst = math.inf
    rng = np.random.default_rng(4)
    for g in np.geomspace(g_lo, g_hi, 60):
        P = 0.5 * np.array([[kp * g, eps], [eps, 1.0]])
        for tau in np.linspace(T / 40, T, 40):
            A, B = _one_period(tau, g, kd, kp)
            gen = np.linalg.eigvals(np.linalg.solve(P, A.T @ P @ A)).real.max()  # A^T P A <= gen P
            assert gen <= 1.0 - c * tau + 1e-12
            worst = min(worst, (1.0 - gen) / tau)
            x, f = rng.normal(size=2), rng.normal()
            beta = math.sqrt(0.5 * (kp * g_hi * tau ** 4 / 4 + eps * tau ** 3 + tau * tau))
            y = A @ x + B * f
            assert math.sqrt(y @ P @ y) <= math.sqrt((1 - c * tau) * (x @ P @ x)) + beta * abs(f) + 1e-12
    assert worst < 1.25 * c
    kd_fast = 2.1 / (T * g_hi)
    assert np.max(np.abs(np.linalg.eigvals(_one_period(T, g_hi, kd_fast, kp)[0]))) > 1.0
    assert mode_rate(kd_fast, kp, eps, T, g_lo, g_hi) == 0.0


def test_pd_terms_against_dense_sampling() -> None:
    """kappa_M, kappa_H and c_N bound a dense random sample of (q2, theta, u); C(q, w) v = C(q, v) w."""
    model, box = Planar2(), PAPER_BOX
    tc = box.mean(axis=1)
    pt = pd_terms(model, box, tc)
    rng = np.random.default_rng(0)
    A0 = np.array([[2.0, 1.0], [1.0, 0.0]])
    for _ in range(300):
        q = np.array([rng.uniform(-1, 1), rng.uniform(0, 2 * math.pi)])
        pick = rng.random(3) if rng.random() < 0.5 else rng.integers(0, 2, 3).astype(float)  # half at vertices
        th = box[:, 0] + pick * (box[:, 1] - box[:, 0])
        M, H, s = model.M(q, th), model.M(q, tc), math.sin(q[1])
        assert np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, -th[1] * s * A0)))) <= pt.kappa_m + 1e-12
        assert np.max(np.abs(np.linalg.eigvals(np.linalg.solve(H, -tc[1] * s * A0)))) <= pt.kappa_h + 1e-12
        w, V = np.linalg.eigh(M)
        Mih = V @ np.diag(w ** -0.5) @ V.T
        u, v = rng.normal(size=2), rng.normal(size=2)
        assert np.linalg.norm(Mih @ model.C(q, u, th) @ Mih, 2) <= pt.c_n * np.linalg.norm(u) + 1e-12
        np.testing.assert_allclose(model.C(q, u, th) @ v, model.C(q, v, th) @ u, atol=1e-12)
        h = 1e-6  # kappa_M is about dM/dq2: finite differences of the model itself
        dM = (model.M(q + [0, h], th) - model.M(q - [0, h], th)) / (2 * h)
        np.testing.assert_allclose(dM, -th[1] * s * A0, atol=1e-8)


def test_certificate_is_honest() -> None:
    """A box with non-positive masses; a low tau_max; Section V's box at v = a = 1 (the bound does not converge)."""
    loose = np.array([[-0.5, 1.5], [-0.5, 0.5], [-0.5, 0.5]])
    c = certify_tube_pd(PointMass(), loose, loose.mean(axis=1), PM_GAINS, LIM1, 0.02, 60.0)
    assert not c.ok and "positive definite" in c.reasons[0]
    c = certify_tube_pd(PointMass(), PM_BOX, PM_BOX.mean(axis=1), PM_GAINS, LIM1, 0.02, 20.0)
    assert not c.ok and "torque demand" in c.reasons[0]
    g = choose_gains_pd(Planar2(), PAPER_BOX, 0.02, LIM1, 60.0)
    c = certify_tube_pd(Planar2(), PAPER_BOX, PAPER_BOX.mean(axis=1), g, LIM1, 0.02, 60.0)
    assert not c.ok and "fixed point" in c.reasons[0]


def test_choose_gains_pd_certifies_and_is_a_grid_optimum() -> None:
    g = choose_gains_pd(Planar2(), P2_BOX, 0.02, LIM1, 60.0)
    c = certify_tube_pd(Planar2(), P2_BOX, P2_BOX.mean(axis=1), g, LIM1, 0.02, 60.0)
    assert c.ok and c.tau_demand <= 60.0
    for k in (0.7 * g.k, 1.3 * g.k):  # a neighbour is not better
        other = certify_tube_pd(Planar2(), P2_BOX, P2_BOX.mean(axis=1), TrackingGains(k, g.lam), LIM1, 0.02, 60.0)
        assert not other.ok or other.rho >= 0.97 * c.rho


@pytest.mark.slow
@pytest.mark.parametrize("T", [0.01, 0.02, 0.05])
def test_tube_pd_sweep(T: float) -> None:
    for model, box in ((Planar2(), P2_BOX), (Planar2(), P2_WIDE), (PointMass(), PM_BOX)):
        for lim in (ReferenceLimits(0.5, 0.5), ReferenceLimits(1.0, 1.0), ReferenceLimits(1.0, 2.0)):
            g = choose_gains_pd(model, box, T, lim, 60.0)
            cert = certify_tube_pd(model, box, box.mean(axis=1), g, lim, T, 60.0)
            if not cert.ok:
                continue
            check(cert, *brute_force(model, box, g, lim, T, int(5.0 / T), thetas_of(box, 16, 7), 8, substeps=8))
