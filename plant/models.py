"""Euler-Lagrange plant models with linear regressors (eq. 1-2).

Every model gives ``M(q)``, ``C(q, dq)``, ``G(q)`` for a parameter vector
``theta`` and the regressor ``Y(q, dq, x, y)`` with
``Y theta = M x + C y + G`` (Property 3).  The same structure serves the true
plant (world, true parameters) and the controller (nominal or estimated
parameters); only the parameter vector differs.

``planar2`` is the Section V model (ref. [73]), read as the standard two-link
planar arm::

    M = [[a1 + 2 a2 cos q2, a3 + a2 cos q2],
         [a3 + a2 cos q2,   a3           ]]
    C = a2 sin q2 [[-dq2, -(dq1 + dq2)],
                   [ dq1,  0          ]],   G = 0.

The paper prints ``M12 = a3 + a2 cos q(1)`` and ``C12 = -a2 + sin q(1) dq(1)``;
with those, ``M' - 2C`` is not skew-symmetric (Property 1 fails), so we read
them as misprints of the arm above (see docs/model.md).

``pointmass`` is a double integrator with an unknown constant force::

    M = m I,  C = 0,  G = (g1, g2),   theta = (m, g1, g2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

__all__ = ["ELModel", "Planar2", "PointMass", "make_model"]


class ELModel(Protocol):
    """Structure of an Euler-Lagrange plant, linear in its parameters."""

    name: str
    dof: int
    nparam: int

    def M(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray: ...

    def C(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> np.ndarray: ...

    def G(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray: ...

    def regressor(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def regressor_rows(self, q: Sequence[float], dq: Sequence[float], x: Sequence[float],
                       y: Sequence[float]) -> list[list[float]]: ...

    def minv_h(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def accel_batch(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, theta: np.ndarray) -> np.ndarray: ...

    def minv_h_many(self, q: np.ndarray, dq: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class Planar2:
    """Two-link planar arm of Section V, theta = (a1, a2, a3)."""

    name = "planar2"
    dof = 2
    nparam = 3

    def M(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        a1, a2, a3 = theta
        c = math.cos(q[1])
        return np.array([[a1 + 2.0 * a2 * c, a3 + a2 * c], [a3 + a2 * c, a3]])

    def C(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> np.ndarray:
        a2s = theta[1] * math.sin(q[1])
        return np.array([[-a2s * dq[1], -a2s * (dq[0] + dq[1])], [a2s * dq[0], 0.0]])

    def G(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return np.zeros(2)

    def regressor(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array(self.regressor_rows(q, dq, x, y))

    def regressor_rows(self, q: Sequence[float], dq: Sequence[float], x: Sequence[float],
                       y: Sequence[float]) -> list[list[float]]:
        """:meth:`regressor` as rows of Python floats (set-membership's every step: no array round trip)."""
        c, s = math.cos(q[1]), math.sin(q[1])
        x1, x2 = float(x[0]), float(x[1])
        y1, y2 = float(y[0]), float(y[1])
        dq1, dq2 = float(dq[0]), float(dq[1])
        return [
            [x1, 2.0 * c * x1 + c * x2 - s * dq2 * y1 - s * (dq1 + dq2) * y2, x2],
            [0.0, c * x1 + s * dq1 * y1, x1 + x2],
        ]

    def regress2(self, q2: float, d1: float, d2: float, x1: float, x2: float, y1: float, y2: float,
                 theta: list[float], e1: float, e2: float) -> tuple[float, float, float, float, float]:
        """``(Y theta, Y^T e)`` of :meth:`regressor` in Python floats (d = 2, the control law's hot path)."""
        c, s = math.cos(q2), math.sin(q2)
        th1, th2, th3 = theta
        y12 = 2.0 * c * x1 + c * x2 - s * d2 * y1 - s * (d1 + d2) * y2
        y22 = c * x1 + s * d1 * y1
        y23 = x1 + x2
        return (x1 * th1 + y12 * th2 + x2 * th3, 0.0 * th1 + y22 * th2 + y23 * th3,
                x1 * e1 + 0.0 * e2, y12 * e1 + y22 * e2, x2 * e1 + y23 * e2)

    def minv_h(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M^{-1}, h) with h = C dq + G, in closed form (2x2)."""
        a1, a2, a3 = float(theta[0]), float(theta[1]), float(theta[2])
        c, s = math.cos(q[1]), math.sin(q[1])
        m11 = a1 + 2.0 * a2 * c
        m12 = a3 + a2 * c
        det = m11 * a3 - m12 * m12
        minv = np.array([[a3 / det, -m12 / det], [-m12 / det, m11 / det]])
        dq1, dq2 = float(dq[0]), float(dq[1])
        a2s = a2 * s
        h = np.array([-a2s * dq2 * dq1 - a2s * (dq1 + dq2) * dq2, a2s * dq1 * dq1])
        return minv, h

    def minv_h_many(self, q: np.ndarray, dq: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M^{-1}, h) at one state for many parameter vectors (G, 3): shapes (G, 2, 2), (G, 2)."""
        a1, a2, a3 = thetas[:, 0], thetas[:, 1], thetas[:, 2]
        c, s = math.cos(q[1]), math.sin(q[1])
        m11 = a1 + 2.0 * a2 * c
        m12 = a3 + a2 * c
        inv_det = 1.0 / (m11 * a3 - m12 * m12)
        minv = np.empty((thetas.shape[0], 2, 2))
        minv[:, 0, 0] = a3 * inv_det
        minv[:, 0, 1] = minv[:, 1, 0] = -m12 * inv_det
        minv[:, 1, 1] = m11 * inv_det
        dq1, dq2 = float(dq[0]), float(dq[1])
        h = np.empty((thetas.shape[0], 2))
        h[:, 0] = -a2 * s * (dq2 * dq1 + (dq1 + dq2) * dq2)
        h[:, 1] = a2 * s * dq1 * dq1
        return minv, h

    def accel_batch(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """ddq = M^{-1}(tau - C dq - G) for stacks q, dq, tau (m, 2) and theta (m, 3)."""
        a1, a2, a3 = theta[:, 0], theta[:, 1], theta[:, 2]
        c, s = np.cos(q[:, 1]), np.sin(q[:, 1])
        dq1, dq2 = dq[:, 0], dq[:, 1]
        m11 = a1 + 2.0 * a2 * c
        m12 = a3 + a2 * c
        det = m11 * a3 - m12 * m12
        a2s = a2 * s
        r1 = tau[:, 0] + a2s * dq2 * dq1 + a2s * (dq1 + dq2) * dq2
        r2 = tau[:, 1] - a2s * dq1 * dq1
        out = np.empty_like(q)
        out[:, 0] = (a3 * r1 - m12 * r2) / det
        out[:, 1] = (-m12 * r1 + m11 * r2) / det
        return out


class PointMass:
    """Planar point mass with an unknown constant force, theta = (m, g1, g2)."""

    name = "pointmass"
    dof = 2
    nparam = 3

    def M(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return float(theta[0]) * np.eye(2)

    def C(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return np.zeros((2, 2))

    def G(self, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return np.array([float(theta[1]), float(theta[2])])

    def regressor(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array(self.regressor_rows(q, dq, x, y))

    def regressor_rows(self, q: Sequence[float], dq: Sequence[float], x: Sequence[float],
                       y: Sequence[float]) -> list[list[float]]:
        return [[float(x[0]), 1.0, 0.0], [float(x[1]), 0.0, 1.0]]

    def regress2(self, q2: float, d1: float, d2: float, x1: float, x2: float, y1: float, y2: float,
                 theta: list[float], e1: float, e2: float) -> tuple[float, float, float, float, float]:
        """``(Y theta, Y^T e)`` of :meth:`regressor` in Python floats."""
        m, g1, g2 = theta
        return (x1 * m + 1.0 * g1 + 0.0 * g2, x2 * m + 0.0 * g1 + 1.0 * g2,
                x1 * e1 + x2 * e2, 1.0 * e1 + 0.0 * e2, 0.0 * e1 + 1.0 * e2)

    def minv_h(self, q: np.ndarray, dq: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = float(theta[0])
        return np.eye(2) / m, np.array([float(theta[1]), float(theta[2])])

    def accel_batch(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return (tau - theta[:, 1:3]) / theta[:, :1]

    def minv_h_many(self, q: np.ndarray, dq: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        minv = np.eye(2)[None, :, :] / thetas[:, 0][:, None, None]
        return minv, thetas[:, 1:3].copy()


def make_model(kind: str) -> ELModel:
    """Model structure for a scenario's ``[model] kind``."""
    if kind == "planar2":
        return Planar2()
    if kind == "pointmass":
        return PointMass()
    raise ValueError(f"unknown model kind {kind!r}")
