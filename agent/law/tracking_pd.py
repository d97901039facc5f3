"""The feedforward + inertia-weighted PD tracking law of the certified-reference layer::

    e = q - r,  s = e' + lam e
    tau = Y(q, dq, r'', r') theta_hat - H(q) (k_d e' + k_p e),   H(q) = M(q, theta_c)  (box centre, fixed)
    theta_hat <- clip(theta_hat - dt Xi Y(q, dq, r'', r')^T s, lo, hi)       (the adaptive law (12), projected)

with ``k_d = gains.k`` and ``k_p = gains.k * gains.lam``, so the feedback is ``k H s``.  The estimate
only enters the reference's own feedforward ``M(theta_hat) r'' + C(theta_hat) r' + G(theta_hat)``; the
error feedback goes through the known inertia H alone.  With ``Y theta = M x + C y + G`` the closed
loop is ``M e'' + (C + k_d H) e' + k_p H e = M(theta~) r'' + C(theta~; q, dq) r' + G(theta~)``,
``theta~ = theta_hat - theta``: the uncertain part multiplies only the reference's bounded signals
(:mod:`agent.safety.tube_pd` certifies the tube).

:func:`tracking_step` is the numpy reference, :func:`tracking_step2` the same operations in Python
floats for d = 2 models with ``regress2``; both have the signatures of :mod:`agent.law.tracking`
(drop-in), and ``tests/unit/agent/law/test_tracking_pd.py`` compares them (Hypothesis, 1e-12).
"""

from __future__ import annotations

import math

import numpy as np

from agent.law.tracking import mhat2
from agent.safety.tube import TrackingGains
from plant.models import ELModel

__all__ = ["TrackingGains", "tracking_step", "tracking_step2", "mhat2"]


def tracking_step(model: ELModel, q: np.ndarray, dq: np.ndarray, r: np.ndarray, dr: np.ndarray, ddr: np.ndarray,
                  theta_hat: np.ndarray, theta_c: np.ndarray, box: np.ndarray, gains: TrackingGains,
                  dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tick of the law: ``(tau, s, theta_hat_next)`` with ``s = e' + lam e``.

    Parameters
    ----------
    model
        Plant structure (regressor and inertia).
    q, dq
        Measured configuration and velocity.
    r, dr, ddr
        The reference and its first two derivatives at this tick (ddr is held over the period).
    theta_hat, theta_c, box
        Current estimate, the parameters of H (box centre) and the (p, 2) box of the projection.
    gains
        k = k_d (1/s), lam = k_p / k_d (1/s), Xi (adaptation gain).
    dt
        Integration step of the adaptive law (s), normally the control period.
    """
    e, de = q - r, dq - dr
    s = de + gains.lam * e
    Y = model.regressor(q, dq, ddr, dr)
    tau = Y @ theta_hat - gains.k * (model.M(q, theta_c) @ s)
    theta_next = np.minimum(np.maximum(theta_hat - dt * gains.Xi * (Y.T @ s), box[:, 0]), box[:, 1])
    return tau, s, theta_next


def tracking_step2(model: ELModel, q: list[float], dq: list[float], r: list[float], dr: list[float],
                   ddr: list[float], theta_hat: list[float], mh: tuple[float, ...],
                   box: tuple[list[float], list[float]], gains: TrackingGains,
                   dt: float) -> tuple[float, float, float, float, list[float]]:
    """:func:`tracking_step` for d = 2 and three parameters in Python floats (same operations).

    ``mh`` is :func:`agent.law.tracking.mhat2`'s packing of H, ``box`` the pair (lo, hi) as lists.
    Returns ``(tau1, tau2, s1, s2, theta_hat_next)``.
    """
    lam, k, gain = gains.lam, gains.k, dt * gains.Xi
    q1, q2 = q
    d1, d2 = dq
    v1, v2 = dr
    a1, a2 = ddr
    s1 = (d1 - v1) + lam * (q1 - r[0])
    s2 = (d2 - v2) + lam * (q2 - r[1])
    yt1, yt2, g1, g2, g3 = model.regress2(q2, d1, d2, a1, a2, v1, v2, theta_hat, s1, s2)  # type: ignore[attr-defined]
    c = math.cos(q2) if mh[1] != 0.0 or mh[3] != 0.0 else 0.0
    m11, m12, m22 = mh[0] + mh[1] * c, mh[2] + mh[3] * c, mh[4]
    tau1 = yt1 - k * (m11 * s1 + m12 * s2)
    tau2 = yt2 - k * (m12 * s1 + m22 * s2)
    (l1, l2, l3), (h1, h2, h3) = box
    th = [min(max(theta_hat[0] - gain * g1, l1), h1), min(max(theta_hat[1] - gain * g2, l2), h2),
          min(max(theta_hat[2] - gain * g3, l3), h3)]
    return tau1, tau2, s1, s2, th
