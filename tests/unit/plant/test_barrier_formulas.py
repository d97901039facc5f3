"""The barrier rows as the paper writes them ((39), (40), the ECBF condition), written out here.

Written for mutants of ``plant.barriers`` that survived ``test_barriers.py`` (docs/testing.md): the
derivative tests there check psi' = f + g . tau, not the bound u, nor the floor of s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plant.barriers import S_FLOOR, Geometry, barrier_terms, geometry_of, safety_terms
from plant.models import Planar2
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"
THETA = np.array([1.1, 0.08, 0.45])


def B39(s: float, sd: float, xi: float, delta: float) -> float:
    """(39): B = -ln(s / (1 + s)) + xi atan(delta s'^2)."""
    return -np.log(s / (1.0 + s)) + xi * np.arctan(delta * sd**2)


def _state(rng: np.random.Generator) -> tuple:
    geom = Geometry(radii=np.array([2.0, 1.0]), con_a=np.array([[1.0, 0.5]]), con_b=np.array([40.0]))
    q, dq = rng.normal(scale=3.0, size=2), rng.normal(size=2)
    p = q + rng.normal(scale=6.0, size=(2, 2))
    p += np.sign(p - q) * 3.0  # keep both obstacles beyond their radii: s > 0
    v, a = rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
    s, sd, al, be = safety_terms(q, dq, p, v, a, geom)
    minv, hh = Planar2().minv_h(q, dq, THETA)
    return s, sd, al, be, minv, hh


def test_paper_rows_are_39_and_40() -> None:
    """psi = B of (39), u = iota / B of (40); psi' = B_s s' + B_sd s'' with s'' = alpha + beta . ddq
    and ddq = Mbar^-1 (tau - hbar), B_s and B_sd by central differences of (39)."""
    rng = np.random.default_rng(4)
    xi, delta, iota = 0.3, 0.7, 25.0
    for _ in range(20):
        s, sd, al, be, minv, hh = _state(rng)
        assert np.all(s > 0)
        bt = barrier_terms("paper", s, sd, al, be, minv, hh, xi, delta, iota, 1.0, 0.25)
        B = np.array([B39(a, b, xi, delta) for a, b in zip(s, sd)])
        np.testing.assert_allclose(bt.psi, B, rtol=1e-12)
        np.testing.assert_allclose(bt.u, iota / B, rtol=1e-12)
        eps = 1e-6
        B_s = np.array([(B39(a * (1 + eps), b, xi, delta) - B39(a * (1 - eps), b, xi, delta)) / (2 * eps * a)
                        for a, b in zip(s, sd)])
        B_sd = np.array([(B39(a, b + eps, xi, delta) - B39(a, b - eps, xi, delta)) / (2 * eps) for a, b in zip(s, sd)])
        tau = rng.normal(scale=20.0, size=2)
        psi_dot = B_s * sd + B_sd * (al + be @ (minv @ (tau - hh)))
        np.testing.assert_allclose(bt.f + bt.g @ tau, psi_dot, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(bt.c, B_sd[:, None] * be, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(bt.g, bt.c @ minv, rtol=1e-12)
        np.testing.assert_array_equal(bt.s, s)
        np.testing.assert_array_equal(bt.sd, sd)


def test_ecbf_rows_are_the_exponential_cbf_condition() -> None:
    """psi = -h', u = alpha1 h' + alpha0 h: psi' <= u is h'' + alpha1 h' + alpha0 h >= 0."""
    rng = np.random.default_rng(6)
    a1, a0 = 1.7, 0.4
    for _ in range(20):
        s, sd, al, be, minv, hh = _state(rng)
        bt = barrier_terms("ecbf", s, sd, al, be, minv, hh, 0.1, 0.1, 30.0, a1, a0)
        tau = rng.normal(scale=20.0, size=2)
        hdd = al + be @ (minv @ (tau - hh))
        np.testing.assert_allclose(bt.psi, -sd, rtol=1e-15)
        np.testing.assert_allclose(bt.f + bt.g @ tau, -hdd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(bt.u, a1 * sd + a0 * s, rtol=1e-15)


def test_the_log_barrier_floors_s() -> None:
    """(39) is undefined for s <= 0: s is read as S_FLOOR there, so the row stays finite and equals
    the row at s = S_FLOOR (and a larger s gives a smaller B)."""
    sd, al, be = np.array([0.3, 0.3, 0.3]), np.zeros(3), np.array([[1.0, 0.0]] * 3)
    minv, hh = np.eye(2), np.zeros(2)
    bt = barrier_terms("paper", np.array([-1.0, 0.0, S_FLOOR]), sd, al, be, minv, hh, 0.1, 0.1, 30.0, 1.0, 0.25)
    assert np.all(np.isfinite(bt.psi)) and np.all(np.isfinite(bt.f)) and np.all(np.isfinite(bt.u))
    np.testing.assert_allclose(bt.psi, B39(S_FLOOR, 0.3, 0.1, 0.1), rtol=1e-15)
    np.testing.assert_allclose(bt.f, bt.f[2], rtol=1e-15)
    assert B39(S_FLOOR, 0.3, 0.1, 0.1) > B39(10 * S_FLOOR, 0.3, 0.1, 0.1)


def test_an_unknown_barrier_kind_is_refused() -> None:
    z = np.zeros(1)
    with pytest.raises(ValueError, match="unknown barrier 'cbf'"):
        barrier_terms("cbf", z, z, z, np.zeros((1, 2)), np.eye(2), np.zeros(2), 0.1, 0.1, 1.0, 1.0, 1.0)


def test_geometry_of_the_paper_scenario() -> None:
    """Section V: six obstacles (radii 4, 4, 5.5, 4, 6, 4), s7 = -q1 + 106, s8 = -q1 - q2 + 184."""
    geom = geometry_of(with_overrides(load_scenario(PAPER), filter="ob-cbf"))
    np.testing.assert_array_equal(geom.radii, [4.0, 4.0, 5.5, 4.0, 6.0, 4.0])
    np.testing.assert_array_equal(geom.con_a, [[1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(geom.con_b, [106.0, 184.0])
    assert geom.n_obstacles == 6 and geom.n_barriers == 8
    assert geom.radii.dtype == geom.con_a.dtype == geom.con_b.dtype == np.float64
    none = Geometry(radii=np.zeros(0), con_a=np.zeros((0, 2)), con_b=np.zeros(0))
    assert none.n_obstacles == 0 and none.n_barriers == 0


def test_planar_ecbf_needs_two_dimensions_and_works_without_constraints() -> None:
    from plant.barriers import PlanarECBF, distance_terms

    with pytest.raises(ValueError, match="^PlanarECBF needs d = 2$"):
        PlanarECBF(Geometry(radii=np.zeros(0), con_a=np.ones((1, 3)), con_b=np.ones(1)))
    geom = Geometry(radii=np.array([1.0, 2.0]), con_a=np.zeros((0, 2)), con_b=np.zeros(0))
    fast = PlanarECBF(geom)
    assert (fast.n_obstacles, fast.n_barriers) == (2, 2)
    q, dq = np.array([0.5, -1.0]), np.array([0.3, 0.2])
    p, v, a = np.array([[4.0, 0.0], [0.0, 5.0]]), np.zeros((2, 2)), np.zeros((2, 2))
    minv, hh = Planar2().minv_h(q, dq, THETA)
    s, bt = fast.terms(q, dq, p, v, a, minv, hh, 2.0, 1.0)
    h, hd, _al, _be = distance_terms(q, dq, p, v, a, geom)
    np.testing.assert_allclose(bt.s, h, rtol=1e-12)
    np.testing.assert_allclose(bt.u, 2.0 * hd + 1.0 * h, rtol=1e-12)
    np.testing.assert_allclose(s, np.sum((q - p) ** 2, axis=1) - geom.radii**2, rtol=1e-12)
