"""Singular values of stacks of 2 x 2 matrices in closed form (the margins' and set-membership's grid sups).

``np.linalg.svd`` runs LAPACK once per matrix: over the start-up grids (tens of thousands of 2 x 2
matrices) it was most of a follower's start-up (0.4 of 0.54 s for the set-membership bounds alone).
For a real 2 x 2 matrix A with ``f = |A|_F^2`` and ``d = det A`` the singular values are the roots of
``s^4 - f s^2 + d^2``: ``s_max^2 = (f + sqrt(f^2 - 4 d^2)) / 2`` and ``s_min = |d| / s_max``
(the quotient, not the difference, keeps s_min accurate when A is near singular).
"""

from __future__ import annotations

import numpy as np

__all__ = ["singular_values"]


def singular_values(a: np.ndarray) -> np.ndarray:
    """Singular values of every matrix of the stack ``a`` (..., n, n), largest first (..., n).

    Closed form for n = 2; ``np.linalg.svd`` otherwise.
    """
    a = np.asarray(a, dtype=float)
    if a.shape[-2:] != (2, 2):
        return np.linalg.svd(a, compute_uv=False)
    # each matrix scaled by its largest entry: the squares and the product below neither overflow nor underflow
    scale = np.abs(a).max(axis=(-2, -1))
    a = a / np.where(scale > 0, scale, 1.0)[..., None, None]
    a11, a12, a21, a22 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1]
    f = a11 * a11 + a12 * a12 + a21 * a21 + a22 * a22
    d = a11 * a22 - a12 * a21
    # f^2 - 4 d^2 = ((a11 - a22)^2 + (a12 + a21)^2) ((a11 + a22)^2 + (a12 - a21)^2): a product of two
    # sums of squares, never negative in floating point (the difference could be, by rounding)
    disc = np.sqrt(((a11 - a22) ** 2 + (a12 + a21) ** 2) * ((a11 + a22) ** 2 + (a12 - a21) ** 2))
    s_max = np.sqrt(0.5 * (f + disc))
    with np.errstate(invalid="ignore", divide="ignore"):
        s_min = np.where(s_max > 0, np.abs(d) / np.where(s_max > 0, s_max, 1.0), 0.0)
    # two equal singular values (a scaled reflection such as [[-1.1, 1], [1, 1.1]]): the quotient can round one
    # step above s_max; the order is part of the contract
    s_min = np.minimum(s_min, s_max)
    return np.stack([s_max, s_min], axis=-1) * scale[..., None]
