"""Characteristic roots of x' = sum_a A_a x(t - tau_a) for constant delays.

Pseudospectral (Chebyshev collocation) discretisation of the infinitesimal
generator, Breda, Maset and Vermiglio, SIAM J. Sci. Comput. 27(2):482-495
(2005): the state is sampled at the N + 1 Chebyshev points of [-tau_max, 0],
d/dtheta becomes the Chebyshev differentiation matrix, and the row of
theta = 0 is the right-hand side with x(-tau_a) interpolated barycentrically.
The rightmost eigenvalues converge spectrally to the rightmost roots.  For the
scalar x' = -k x(t - T) the roots are W_j(-k T)/T (Lambert W), used to test
the discretisation.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["cheb", "generator_matrix", "rightmost_root", "lambert_rightmost"]


def cheb(N: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points x_j = cos(j pi / N) on [-1, 1] and the differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.ones(N + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(N + 1)
    dX = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    return x, D


def _interp_row(nodes: np.ndarray, s: float) -> np.ndarray:
    """Barycentric Lagrange weights at point s for Chebyshev points of the second kind."""
    N = nodes.size - 1
    w = (-1.0) ** np.arange(N + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    diff = s - nodes
    hit = np.isclose(diff, 0.0, atol=1e-14 * max(1.0, abs(s)))
    if hit.any():
        out = np.zeros(N + 1)
        out[np.argmax(hit)] = 1.0
        return out
    q = w / diff
    return q / q.sum()


def generator_matrix(A_list: Sequence[np.ndarray], taus: Sequence[float], N: int = 32) -> np.ndarray:
    """Collocation matrix of the infinitesimal generator, order (N + 1) m.

    Parameters
    ----------
    A_list : sequence of (m, m) arrays
        Delayed coefficient matrices A_a.
    taus : sequence of float
        Constant delays tau_a >= 0 (tau_a = 0 terms act instantaneously).
    N : int
        Polynomial degree.
    """
    A_list = [np.asarray(A, dtype=float) for A in A_list]
    m = A_list[0].shape[0]
    tmax = max(max(taus), 1e-12)
    x, D = cheb(N)
    theta = 0.5 * tmax * (x - 1.0)  # theta_0 = 0, theta_N = -tmax
    Dt = (2.0 / tmax) * D
    G = np.kron(Dt, np.eye(m))
    top = np.zeros((m, (N + 1) * m))
    for A, tau in zip(A_list, taus):
        top += np.kron(_interp_row(theta, -float(tau))[None, :], A)
    G[:m, :] = top
    return G


def rightmost_root(A_list: Sequence[np.ndarray], taus: Sequence[float], N: int = 32) -> complex:
    """Rightmost characteristic root (approximation by :func:`generator_matrix`)."""
    ev = np.linalg.eigvals(generator_matrix(A_list, taus, N))
    return complex(ev[np.argmax(ev.real)])


def lambert_rightmost(k: float, T: float) -> complex:
    """Rightmost root of s + k e^{-s T} = 0 (x' = -k x(t - T)): W_0(-k T) / T."""
    from scipy.special import lambertw

    return complex(lambertw(-k * T, 0) / T)
