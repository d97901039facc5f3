"""The tracking law of the certified-reference layer: the paper's (11)-(12) with zeta replaced
by the follower's own reference r (a double integrator, |r'| <= v_max, |r''| <= a_max)::

    e = q - r,  y = r' - lam e,  x = r'' - lam (dq - r'),  s = dq - y      (the paper's vartheta)
    tau = Y(q, dq, x, y) theta_hat - k Mhat(q) s,   Mhat(q) = M(q, theta_c)  (box centre, fixed)
    theta_hat <- clip(theta_hat - dt Xi Y^T s, lo, hi)                    (projection onto the box)

The inertia-weighted gain ``k Mhat`` keeps the sampled loop stable over the whole box
(``k T sup eig(M^-1 Mhat) < 1``, :mod:`agent.safety.tube`), where the paper's ``K I`` is not.

:func:`tracking_step` is the numpy reference; :func:`tracking_step2` the same operations in
Python floats for d = 2 models with ``regress2`` (planar2, pointmass): two dozen numpy calls on
2-vectors cost several times their arithmetic, and the follower step has ~50-100 us.
"""

from __future__ import annotations

import math

import numpy as np

from agent.safety.tube import TrackingGains
from plant.models import ELModel

__all__ = ["TrackingGains", "tracking_step", "tracking_step2", "mhat2"]


def tracking_step(model: ELModel, q: np.ndarray, dq: np.ndarray, r: np.ndarray, dr: np.ndarray, ddr: np.ndarray,
                  theta_hat: np.ndarray, theta_c: np.ndarray, box: np.ndarray, gains: TrackingGains,
                  dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of the law: ``(tau, s, theta_hat_next)``.

    Parameters
    ----------
    model
        Plant structure (regressor and inertia).
    q, dq
        Measured configuration and velocity.
    r, dr, ddr
        The reference and its first two derivatives at this tick (ddr is held over the period).
    theta_hat, theta_c, box
        Current estimate, the parameters of Mhat (box centre) and the (p, 2) box of the projection.
    gains
        k (1/s), lam (1/s), Xi.
    dt
        Integration step of the adaptive law (s), normally the control period.
    """
    e = q - r
    y = dr - gains.lam * e
    x = ddr - gains.lam * (dq - dr)
    s = dq - y
    Y = model.regressor(q, dq, x, y)
    tau = Y @ theta_hat - gains.k * (model.M(q, theta_c) @ s)
    theta_next = np.minimum(np.maximum(theta_hat - dt * gains.Xi * (Y.T @ s), box[:, 0]), box[:, 1])
    return tau, s, theta_next


def mhat2(model: ELModel, theta_c: np.ndarray) -> tuple[float, float, float, float, float]:
    """Coefficients ``(m11_0, m11_c, m12_0, m12_c, m22)`` packed for :func:`tracking_step2`:
    Mhat(q) = [[m11_0 + m11_c cos q2, m12_0 + m12_c cos q2], [., m22]] for planar2 and pointmass."""
    if model.name == "planar2":
        a1, a2, a3 = (float(v) for v in theta_c)
        return (a1, 2.0 * a2, a3, a2, a3)
    if model.name == "pointmass":
        m = float(theta_c[0])
        return (m, 0.0, 0.0, 0.0, m)
    raise ValueError(f"tracking_step2: no scalar inertia for {model.name!r}")


def tracking_step2(model: ELModel, q: list[float], dq: list[float], r: list[float], dr: list[float],
                   ddr: list[float], theta_hat: list[float], mh: tuple[float, ...], box: tuple[list[float], list[float]],
                   gains: TrackingGains, dt: float) -> tuple[float, float, float, float, list[float]]:
    """:func:`tracking_step` for d = 2 and three parameters in Python floats (same operations, same order).

    ``mh`` is :func:`mhat2`'s packing of Mhat, ``box`` the pair (lo, hi) as lists.  Returns
    ``(tau1, tau2, s1, s2, theta_hat_next)``; ``tests/unit/agent/law/test_tracking.py`` compares it
    with the reference (Hypothesis, 1e-12).
    """
    lam, k, gain = gains.lam, gains.k, dt * gains.Xi
    q1, q2 = q
    d1, d2 = dq
    r1, r2 = r
    v1, v2 = dr
    a1, a2 = ddr
    e1, e2 = q1 - r1, q2 - r2
    y1, y2 = v1 - lam * e1, v2 - lam * e2
    x1, x2 = a1 - lam * (d1 - v1), a2 - lam * (d2 - v2)
    s1, s2 = d1 - y1, d2 - y2
    yt1, yt2, g1, g2, g3 = model.regress2(q2, d1, d2, x1, x2, y1, y2, theta_hat, s1, s2)  # type: ignore[attr-defined]
    c = math.cos(q2) if mh[1] != 0.0 or mh[3] != 0.0 else 0.0
    m11, m12, m22 = mh[0] + mh[1] * c, mh[2] + mh[3] * c, mh[4]
    tau1 = yt1 - k * (m11 * s1 + m12 * s2)
    tau2 = yt2 - k * (m12 * s1 + m22 * s2)
    (l1, l2, l3), (h1, h2, h3) = box
    th = [min(max(theta_hat[0] - gain * g1, l1), h1), min(max(theta_hat[1] - gain * g2, l2), h2),
          min(max(theta_hat[2] - gain * g3, l3), h3)]
    return tau1, tau2, s1, s2, th
