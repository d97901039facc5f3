"""EL models: Properties 1-3 of Section II, checked against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.models import Planar2, PointMass

vec2 = st.lists(st.floats(-50, 50, allow_nan=False), min_size=2, max_size=2).map(np.array)
small2 = st.lists(st.floats(-5, 5, allow_nan=False), min_size=2, max_size=2).map(np.array)
# parameters of the Section V class (true 1.3/0.06/0.3, nominal 1/0.1/0.5 +- 0.1)
planar_theta = st.tuples(st.floats(0.9, 1.5), st.floats(0.0, 0.2), st.floats(0.2, 0.6)).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vec2, small2, planar_theta)
def test_property1_skew_symmetry(q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> None:
    """a'(M' - 2C)a = 0 with M' = dM/dt along dq, by central finite differences."""
    m = Planar2()
    h = 1e-6
    Mdot = (m.M(q + h * dq, theta) - m.M(q - h * dq, theta)) / (2 * h)
    S = Mdot - 2.0 * m.C(q, dq, theta)
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-6 * (1 + np.abs(dq).max()))


@settings(max_examples=200, deadline=None)
@given(vec2, planar_theta)
def test_property2_bounded_spd_inertia(q: np.ndarray, theta: np.ndarray) -> None:
    M = Planar2().M(q, theta)
    np.testing.assert_allclose(M, M.T)
    eig = np.linalg.eigvalsh(M)
    # det = a1 a3 - a3^2 - a2^2 cos^2 q2 + ...: positive on this parameter class
    assert eig.min() > 1e-3
    assert eig.max() < 3.0


@pytest.mark.parametrize("model_cls", [Planar2, PointMass])
@settings(max_examples=150, deadline=None)
@given(q=vec2, dq=small2, x=small2, y=small2, theta=planar_theta)
def test_property3_regressor(model_cls: type, q: np.ndarray, dq: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> None:
    """Y(q, dq, x, y) theta == M x + C y + G."""
    m = model_cls()
    lhs = m.regressor(q, dq, x, y) @ theta
    rhs = m.M(q, theta) @ x + m.C(q, dq, theta) @ y + m.G(q, theta)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("model_cls", [Planar2, PointMass])
@settings(max_examples=100, deadline=None)
@given(q=vec2, dq=small2, tau=small2, theta=planar_theta)
def test_closed_form_dynamics_match_matrices(model_cls: type, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, theta: np.ndarray) -> None:
    m = model_cls()
    minv, h = m.minv_h(q, dq, theta)
    M = m.M(q, theta)
    np.testing.assert_allclose(minv @ M, np.eye(2), atol=1e-9)
    np.testing.assert_allclose(h, m.C(q, dq, theta) @ dq + m.G(q, theta), atol=1e-9)
    acc = np.linalg.solve(M, tau - h)
    batch = m.accel_batch(q[None], dq[None], tau[None], theta[None])[0]
    np.testing.assert_allclose(batch, acc, rtol=1e-9, atol=1e-9)


def test_paper_misprint_reading_breaks_property1() -> None:
    """The literal printed M12 = a3 + a2 cos q1 gives a non-skew M' - 2C: the reading is needed."""
    theta = np.array([1.3, 0.06, 0.3])
    q, dq = np.array([0.7, 1.1]), np.array([0.9, -0.4])

    def M_lit(q: np.ndarray) -> np.ndarray:
        a1, a2, a3 = theta
        return np.array([[a1 + 2 * a2 * np.cos(q[1]), a3 + a2 * np.cos(q[0])], [a3 + a2 * np.cos(q[0]), a3]])

    C_lit = np.array([[-2 * theta[1] * np.sin(q[1]) * dq[1], -theta[1] + np.sin(q[0]) * dq[0]],
                      [-theta[1] + np.sin(q[0]) * dq[0], 0.0]])
    h = 1e-6
    S = (M_lit(q + h * dq) - M_lit(q - h * dq)) / (2 * h) - 2 * C_lit
    assert np.abs(S + S.T).max() > 1e-2


# -- the batched forms against the matrices, row by row (written for mutants of plant.models) -------

def _planar_thetas(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(0.9, 1.5, n), rng.uniform(0.0, 0.2, n), rng.uniform(0.2, 0.6, n)])


@pytest.mark.parametrize("model_cls", [Planar2, PointMass])
def test_batched_dynamics_agree_with_the_matrices_row_by_row(model_cls: type) -> None:
    """accel_batch on a stack of distinct states and parameters: each row is
    solve(M(q_i, theta_i), tau_i - C(q_i, dq_i, theta_i) dq_i - G(q_i, theta_i))."""
    rng = np.random.default_rng(8)
    m, n = model_cls(), 7
    q, dq, tau = rng.normal(scale=3.0, size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(scale=5.0, size=(n, 2))
    theta = _planar_thetas(rng, n)
    out = m.accel_batch(q, dq, tau, theta)
    assert out.shape == (n, 2)
    for i in range(n):
        M, C, G = m.M(q[i], theta[i]), m.C(q[i], dq[i], theta[i]), m.G(q[i], theta[i])
        np.testing.assert_allclose(out[i], np.linalg.solve(M, tau[i] - C @ dq[i] - G), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("model_cls", [Planar2, PointMass])
def test_minv_h_for_many_parameter_vectors(model_cls: type) -> None:
    """minv_h_many at one state: (inv(M(q, theta_g)), C(q, dq, theta_g) dq + G(q, theta_g)) for each g."""
    rng = np.random.default_rng(9)
    m = model_cls()
    q, dq = rng.normal(scale=3.0, size=2), rng.normal(size=2)
    thetas = _planar_thetas(rng, 6)
    minv, h = m.minv_h_many(q, dq, thetas)
    assert minv.shape == (6, 2, 2) and h.shape == (6, 2)
    for g, th in enumerate(thetas):
        np.testing.assert_allclose(minv[g], np.linalg.inv(m.M(q, th)), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(h[g], m.C(q, dq, th) @ dq + m.G(q, th), rtol=1e-10, atol=1e-12)
    # the result owns its memory: writing to h does not change the parameters
    h[:] = 0.0
    assert np.all(thetas[:, 1:] != 0.0)


def test_point_mass_is_a_double_integrator_with_a_constant_force() -> None:
    """M = m I, C = 0, G = (g1, g2): ddq = (tau - g) / m, independent of q and dq."""
    m, theta = PointMass(), np.array([2.0, 0.5, -1.0])
    q, dq, tau = np.array([3.0, -7.0]), np.array([10.0, 4.0]), np.array([1.0, 1.0])
    np.testing.assert_array_equal(m.M(q, theta), [[2.0, 0.0], [0.0, 2.0]])
    np.testing.assert_array_equal(m.C(q, dq, theta), np.zeros((2, 2)))
    np.testing.assert_array_equal(m.G(q, theta), [0.5, -1.0])
    minv, h = m.minv_h(q, dq, theta)
    np.testing.assert_array_equal(minv, [[0.5, 0.0], [0.0, 0.5]])
    np.testing.assert_array_equal(h, [0.5, -1.0])
    np.testing.assert_allclose(m.accel_batch(q[None], dq[None], tau[None], theta[None])[0], [0.25, 1.0])
    np.testing.assert_array_equal(m.regressor(q, dq, np.array([3.0, 4.0]), dq), [[3.0, 1.0, 0.0], [4.0, 0.0, 1.0]])


def test_planar_arm_at_a_written_out_state() -> None:
    """The Section V arm at q2 = pi/3 (cos = 1/2, sin = sqrt(3)/2), theta = (1.3, 0.06, 0.3)."""
    m, theta = Planar2(), np.array([1.3, 0.06, 0.3])
    q, dq = np.array([0.4, np.pi / 3]), np.array([1.0, 2.0])
    np.testing.assert_allclose(m.M(q, theta), [[1.3 + 0.06, 0.3 + 0.03], [0.3 + 0.03, 0.3]], rtol=1e-14)
    a2s = 0.06 * np.sqrt(3) / 2
    np.testing.assert_allclose(m.C(q, dq, theta), [[-a2s * 2.0, -a2s * 3.0], [a2s * 1.0, 0.0]], rtol=1e-14)
    np.testing.assert_array_equal(m.G(q, theta), [0.0, 0.0])


def test_make_model_knows_the_two_kinds() -> None:
    from plant.models import make_model

    assert isinstance(make_model("planar2"), Planar2) and isinstance(make_model("pointmass"), PointMass)
    assert (make_model("planar2").name, make_model("pointmass").name) == ("planar2", "pointmass")
    with pytest.raises(ValueError, match="unknown model kind 'arm3'"):
        make_model("arm3")
