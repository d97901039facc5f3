"""Barrier terms against finite differences along a smooth trajectory."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from plant.barriers import Geometry, PlanarECBF, barrier_terms, distance_terms, safety_terms
from plant.models import Planar2

THETA = np.array([1.1, 0.08, 0.45])
GEOM = Geometry(radii=np.array([2.0, 1.5]), con_a=np.array([[1.0, 0.0], [1.0, 1.0]]), con_b=np.array([20.0, 30.0]))


def traj(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.array([3 * np.cos(0.7 * t) + t, 2 * np.sin(1.3 * t)])
    dq = np.array([-2.1 * np.sin(0.7 * t) + 1, 2.6 * np.cos(1.3 * t)])
    ddq = np.array([-1.47 * np.cos(0.7 * t), -3.38 * np.sin(1.3 * t)])
    return q, dq, ddq


def obstacles(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.array([[8 + 0.5 * t**2, -4.0], [np.sin(t), 6 + np.cos(2 * t)]])
    v = np.array([[t, 0.0], [np.cos(t), -2 * np.sin(2 * t)]])
    a = np.array([[1.0, 0.0], [-np.sin(t), -4 * np.cos(2 * t)]])
    return p, v, a


def s_of(t: float) -> np.ndarray:
    q, dq, _ = traj(t)
    return safety_terms(q, dq, *obstacles(t), GEOM)[0]


@pytest.mark.parametrize("t", [0.4, 1.7, 3.2])
def test_safety_terms_derivatives(t: float) -> None:
    q, dq, ddq = traj(t)
    s, sd, alpha, beta = safety_terms(q, dq, *obstacles(t), GEOM)
    h = 1e-4
    fd1 = (s_of(t + h) - s_of(t - h)) / (2 * h)
    fd2 = (s_of(t + h) - 2 * s_of(t) + s_of(t - h)) / h**2
    np.testing.assert_allclose(sd, fd1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(alpha + beta @ ddq, fd2, rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("kind", ["ecbf", "paper"])
@pytest.mark.parametrize("t", [0.4, 1.7, 3.2])
def test_psi_derivative_under_nominal_model(kind: str, t: float) -> None:
    """psi' computed as f + g.tau equals d psi/dt when tau reproduces the trajectory."""
    model = Planar2()

    def psi_at(tt: float) -> np.ndarray:
        q, dq, _ = traj(tt)
        s, sd, al, be = safety_terms(q, dq, *obstacles(tt), GEOM)
        minv, hh = model.minv_h(q, dq, THETA)
        return barrier_terms(kind, s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25).psi

    q, dq, ddq = traj(t)
    s, sd, al, be = safety_terms(q, dq, *obstacles(t), GEOM)
    assert np.all(s > 0)
    minv, hh = model.minv_h(q, dq, THETA)
    bt = barrier_terms(kind, s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
    tau = model.M(q, THETA) @ ddq + hh
    h = 1e-5
    fd = (psi_at(t + h) - psi_at(t - h)) / (2 * h)
    np.testing.assert_allclose(bt.f + bt.g @ tau, fd, rtol=1e-5, atol=1e-5)


def test_paper_barrier_loses_control_authority_when_slow() -> None:
    """(39): the only torque-dependent term is xi atan(delta s'^2), so L_g B -> 0 as s' -> 0."""
    model = Planar2()
    q = np.array([10.0, 0.0])
    obs = (np.array([[12.5, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    geom = Geometry(radii=np.array([2.0]), con_a=np.zeros((0, 2)), con_b=np.zeros(0))
    norms = []
    for speed in [1.0, 0.1, 0.01, 0.001]:
        dq = np.array([speed, 0.0])
        s, sd, al, be = safety_terms(q, dq, *obs, geom)
        minv, hh = model.minv_h(q, dq, THETA)
        bt = barrier_terms("paper", s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
        norms.append(float(np.linalg.norm(bt.g)))
        ecbf = barrier_terms("ecbf", s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
        assert np.linalg.norm(ecbf.g) > 1.0  # the ECBF keeps its authority: |g| = 2|q - p| |Mbar^-1 row|
    # |L_g B| = |B_sd| |beta Mbar^-1| with B_sd ~ 2 xi delta s' for small s': linear in the speed
    assert norms[-1] / norms[-2] == pytest.approx(0.1, rel=1e-3)
    assert norms[-1] < 1e-2 * norms[0]
    assert all(a > b for a, b in zip(norms, norms[1:]))


def test_paper_barrier_far_rows_bind_at_large_torque() -> None:
    """(39)'s arctan term: an obstacle 51 units beyond its danger radius constrains tau at actuator scale."""
    model = Planar2()
    geom = Geometry(radii=np.array([4.0]), con_a=np.zeros((0, 2)), con_b=np.zeros(0))
    q = np.array([10.0, 0.0])
    obs = (np.array([[65.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    binds, ecbf_binds = [], []
    for v in np.linspace(0.005, 0.2, 40):
        dq = np.array([v, 0.0])  # slowly approaching the obstacle at x = 65
        s, sd, al, be = safety_terms(q, dq, *obs, geom)
        assert s[0] > 2900
        minv, hh = model.minv_h(q, dq, THETA)
        bt = barrier_terms("paper", s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
        binds.append(float((bt.u - bt.f)[0] / np.linalg.norm(bt.g[0])))  # |tau| along g where g.tau <= u - f binds
        ecbf = barrier_terms("ecbf", *distance_terms(q, dq, *obs, geom), minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
        ecbf_binds.append(float((ecbf.u - ecbf.f)[0] / np.linalg.norm(ecbf.g[0])))
    assert 0 < min(binds) < 70.0, min(binds)  # Section V runs with torques up to 60 in its first seconds
    # ... and where it binds is an artefact of the arctan slope, not of the geometry: both a slower
    # and a faster approach are far less constrained than a middle speed (non-monotone in speed)
    k = int(np.argmin(binds))
    assert 0 < k < len(binds) - 1
    assert binds[0] > 10 * binds[k] and binds[-1] > 10 * binds[k]
    # the ECBF row encodes a braking envelope h'' >= -alpha1 h' - alpha0 h: the faster the approach,
    # the tighter the row, monotonically
    assert all(a > b for a, b in zip(ecbf_binds, ecbf_binds[1:]))


def test_model_error_depends_on_torque() -> None:
    """With only the nominal M known, Delta = c.(M^-1 - Mbar^-1) tau + ...: Lemma 3 needs tau-independence."""
    model = Planar2()
    q, dq = np.array([20.0, 60.0]), np.array([0.2, -0.1])
    true, nominal = np.array([1.3, 0.06, 0.3]), np.array([1.0, 0.1, 0.5])
    minv_t, h_t = model.minv_h(q, dq, true)
    minv_n, h_n = model.minv_h(q, dq, nominal)
    c = np.array([0.6, 0.8])

    def delta(tau: np.ndarray) -> float:
        return float(c @ (minv_t @ (tau - h_t) - minv_n @ (tau - h_n)))

    d0, d1 = delta(np.zeros(2)), delta(np.array([0.0, 5.0]))
    assert abs(d1 - d0) > 1.0  # a torque step of 5 moves Delta by more than 1 (units of h'')
    # in some directions the nominal model gets the sign of the acceleration wrong
    ratios = []
    for ang in np.linspace(0, np.pi, 50):
        u = np.array([np.cos(ang), np.sin(ang)])
        ratios.append(abs(c @ (minv_t - minv_n) @ u) / abs(c @ minv_n @ u + 1e-12))
    assert max(ratios) > 1.0


def test_clearances_define_the_same_safe_sets() -> None:
    """s = h (h + 2 r) for obstacles and s = h |a| for half-planes, so s > 0 <=> h > 0."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        q, dq = rng.normal(scale=10, size=2), rng.normal(size=2)
        obs = obstacles(float(rng.uniform(0, 5)))
        s, *_ = safety_terms(q, dq, *obs, GEOM)
        h, *_ = distance_terms(q, dq, *obs, GEOM)
        no = GEOM.n_obstacles
        np.testing.assert_allclose(h[:no] * (h[:no] + 2 * GEOM.radii), s[:no], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(h[no:] * np.linalg.norm(GEOM.con_a, axis=1), s[no:], rtol=1e-12, atol=1e-12)
        assert np.array_equal(h > 0, s > 0)


@pytest.mark.parametrize("t", [0.4, 1.7])
def test_distance_terms_derivatives(t: float) -> None:
    def h_of(tt: float) -> np.ndarray:
        q, dq, _ = traj(tt)
        return distance_terms(q, dq, *obstacles(tt), GEOM)[0]

    q, dq, ddq = traj(t)
    h, hd, alpha, beta = distance_terms(q, dq, *obstacles(t), GEOM)
    eps = 1e-4
    np.testing.assert_allclose(hd, (h_of(t + eps) - h_of(t - eps)) / (2 * eps), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(alpha + beta @ ddq, (h_of(t + eps) - 2 * h + h_of(t - eps)) / eps**2, rtol=1e-4, atol=1e-4)


@settings(max_examples=200, deadline=None)
@given(
    q=arrays(np.float64, 2, elements=st.floats(-50, 50)),
    dq=arrays(np.float64, 2, elements=st.floats(-5, 5)),
    obs=arrays(np.float64, (3, 3, 2), elements=st.floats(-50, 50)),
    theta=st.tuples(st.floats(0.9, 1.5), st.floats(0.0, 0.2), st.floats(0.2, 0.6)),
    alphas=st.tuples(st.floats(0.1, 5.0), st.floats(0.01, 5.0)),
    recover=st.booleans(),
)
def test_planar_ecbf_matches_vectorised_reference(q, dq, obs, theta, alphas, recover) -> None:
    """The fused scalar kernel equals distance_terms + barrier_terms("ecbf") and the paper's s (with the
    kinematic rows outside the inner set, ``recover``, and without)."""
    p, v, a = obs
    assume(np.all(np.linalg.norm(q - p, axis=1) > 1e-3))
    geom = Geometry(radii=np.array([2.0, 1.5, 0.5]), con_a=np.array([[1.0, 0.0], [1.0, 1.0], [-0.3, 2.0]]),
                    con_b=np.array([20.0, 30.0, -4.0]))
    minv, hh = Planar2().minv_h(q, dq, np.array(theta))
    hv, hd, al, be = distance_terms(q, dq, p, v, a, geom)
    ref = barrier_terms("ecbf", hv, hd, al, be, minv, hh, 0.0, 0.0, 0.0, *alphas, recover)
    s_ref = safety_terms(q, dq, p, v, a, geom)[0]
    s_fast, fast = PlanarECBF(geom).terms(q, dq, p, v, a, minv, hh, *alphas, recover)
    for name in ("s", "sd", "psi", "f", "c", "g", "u"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-12, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(s_fast, s_ref, rtol=1e-9, atol=1e-7)
