"""Bisections on the normalised certificate: largest delay product c* and decay rate nu*.

Both rely on inclusion: a certificate for delays in [0, c] covers every
smaller bound, so the lower end of a bracket is always a certified value.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from .lmi import Certificate, _nonzero_classes, certify

__all__ = ["max_product", "max_decay"]


def _bisect(cert_at: Callable[[float], Certificate], lo: float, hi: float,
            rtol: float) -> tuple[float, int, float]:
    """Shrink the bracket [lo, hi] (lo certified, hi not) to ``rtol * hi``; the certified end,
    the solves and their time."""
    n, total = 0, 0.0
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        cert = cert_at(mid)
        n += 1
        total += cert.solve_s
        if cert.feasible:
            lo = mid
        else:
            hi = mid
    return lo, n, total


def max_product(
    L_classes: Sequence[np.ndarray],
    gamma: float | None,
    nu: float = 0.0,
    rtol: float = 1e-3,
    c_hi: float | None = None,
    solver: str = "CLARABEL",
    reduce: bool = True,
) -> tuple[float, int, float]:
    """Largest certified normalised delay c* = k*phi (bisection).

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians.
    gamma : float or None
        Delay-rate bound.
    nu : float
        Normalised decay rate to certify.
    rtol : float
        Relative width of the final bracket.
    c_hi : float, optional
        Initial upper bracket; doubled until infeasible.
    solver : str
        cvxpy solver.

    Returns
    -------
    c_star, n_solves, solve_s
        c_star is the lower end of the final bracket (certified), 0.0 when
        not even c -> 0 is certified.
    """
    n = 0
    total = 0.0
    Ls = _nonzero_classes(L_classes)
    if c_hi is None:
        rho = max(abs(np.linalg.eigvals(sum(Ls))).max(), 1e-12)
        c_hi = 1.0 / rho  # for a scalar loop the exact bound is pi/2 / rho
    lo, hi = 0.0, float(c_hi)
    while True:
        cert = certify(Ls, hi, gamma, nu, solver, reduce)
        n += 1
        total += cert.solve_s
        if not cert.feasible:
            break
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return math.inf, n, total
    if lo == 0.0:
        cert = certify(Ls, 1e-6 * hi, gamma, nu, solver, reduce)
        n += 1
        total += cert.solve_s
        if not cert.feasible:
            return 0.0, n, total
        lo = 1e-6 * hi
    lo, k, t = _bisect(lambda x: certify(Ls, x, gamma, nu, solver, reduce), lo, hi, rtol)
    return lo, n + k, total + t


def max_decay(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    rtol: float = 1e-2,
    solver: str = "CLARABEL",
    reduce: bool = True,
) -> tuple[float, int, float]:
    """Largest certified normalised decay rate nu* = alpha/k at delay bound c (bisection).

    Returns
    -------
    nu_star, n_solves, solve_s
        nu_star = 0.0 when even nu = 0 fails; multiply by k for alpha in 1/s.
    """
    Ls = _nonzero_classes(L_classes)
    total = 0.0
    cert = certify(Ls, c, gamma, 0.0, solver, reduce)
    n = 1
    total += cert.solve_s
    if not cert.feasible:
        return 0.0, n, total
    # without delay the decay rate of y' = -L y is min Re eig(L): an upper bracket
    hi = float(np.linalg.eigvals(sum(Ls)).real.min())
    lo = 0.0
    lo, k, t = _bisect(lambda x: certify(Ls, c, gamma, x, solver, reduce), lo, hi, rtol)
    return lo, n + k, total + t
