"""The feedforward + PD tracking law (agent.law.tracking_pd): the float path against the numpy
reference (Hypothesis, 1e-12) and the law against an independent evaluation through M, C, G."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.law.tracking_pd import TrackingGains, mhat2, tracking_step, tracking_step2
from plant.models import Planar2, PointMass

TOL = 1e-12
fl = st.floats(-20.0, 20.0, allow_nan=False)
BOXES = {"planar2": np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]]),
         "pointmass": np.array([[0.5, 1.5], [-1.5, 1.5], [-2.8, 2.8]])}


def model_of(kind: str) -> Planar2 | PointMass:
    return Planar2() if kind == "planar2" else PointMass()


@settings(max_examples=100, deadline=None)
@given(st.lists(fl, min_size=10, max_size=10), st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
       st.floats(0.1, 40.0), st.floats(0.05, 10.0), st.floats(0.0, 5.0), st.sampled_from(["planar2", "pointmass"]))
def test_fast_path_is_the_reference(v: list[float], u: list[float], k: float, lam: float, Xi: float, kind: str) -> None:
    model, box = model_of(kind), BOXES[kind]
    q, dq, r, dr, ddr = (np.array(v[i:i + 2]) for i in (0, 2, 4, 6, 8))
    theta = box[:, 0] + np.array(u) * (box[:, 1] - box[:, 0])
    tc, g, dt = box.mean(axis=1), TrackingGains(k, lam, Xi), 0.02
    tau, s, th = tracking_step(model, q, dq, r, dr, ddr, theta, tc, box, g, dt)
    t1, t2, s1, s2, th2 = tracking_step2(model, q.tolist(), dq.tolist(), r.tolist(), dr.tolist(), ddr.tolist(),
                                         theta.tolist(), mhat2(model, tc), (box[:, 0].tolist(), box[:, 1].tolist()),
                                         g, dt)
    scale = 1.0 + float(np.max(np.abs(tau)))
    np.testing.assert_allclose([t1, t2], tau, rtol=TOL, atol=TOL * scale)
    np.testing.assert_allclose([s1, s2], s, rtol=TOL, atol=TOL * (1.0 + float(np.max(np.abs(s)))))
    np.testing.assert_allclose(th2, th, rtol=TOL, atol=TOL * 10.0)


@settings(max_examples=100, deadline=None)
@given(st.lists(fl, min_size=10, max_size=10), st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
       st.sampled_from(["planar2", "pointmass"]))
def test_law_is_feedforward_plus_pd(v: list[float], u: list[float], kind: str) -> None:
    """tau = M(theta_hat) r'' + C(q, dq, theta_hat) r' + G(theta_hat) - M(theta_c) (k_d e' + k_p e) with
    k_d = k, k_p = k lam; the adaptation moves theta_hat along -Y^T s and stays in the box."""
    model, box = model_of(kind), BOXES[kind]
    q, dq, r, dr, ddr = (np.array(v[i:i + 2]) for i in (0, 2, 4, 6, 8))
    th = box[:, 0] + np.array(u) * (box[:, 1] - box[:, 0])
    tc, g = box.mean(axis=1), TrackingGains(7.0, 1.5, 0.3)
    tau, s, th_next = tracking_step(model, q, dq, r, dr, ddr, th, tc, box, g, 0.02)
    e, de = q - r, dq - dr
    want = (model.M(q, th) @ ddr + model.C(q, dq, th) @ dr + model.G(q, th)
            - model.M(q, tc) @ (g.k * de + g.k * g.lam * e))
    np.testing.assert_allclose(tau, want, rtol=1e-10, atol=1e-9 * (1.0 + np.max(np.abs(want))))
    np.testing.assert_allclose(s, de + g.lam * e, atol=1e-12 * (1 + np.max(np.abs(s))))
    assert np.all(th_next >= box[:, 0]) and np.all(th_next <= box[:, 1])
    Y = model.regressor(q, dq, ddr, dr)
    free = np.clip(th - 0.02 * g.Xi * (Y.T @ s), box[:, 0], box[:, 1])
    np.testing.assert_allclose(th_next, free, atol=1e-12)
