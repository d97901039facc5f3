"""The known parameter box and Property 2 (a positive-definite inertia) over it.

Both models are linear in theta, so M(q, theta) is affine in theta and lambda_min(M(q, .))
is concave: its minimum over a box is at a corner.  Over q the worst case is closed form:

* ``planar2`` (theta = a1, a2, a3): M22 = a3 and det M = a1 a3 - a3^2 - a2^2 cos^2 q2, smallest
  at cos^2 q2 = 1 (q2 = 0 or pi), so M(q, theta) is positive definite for every q iff
  a3 > 0 and a3 (a1 - a3) - a2^2 > 0;
* ``pointmass`` (theta = m, g1, g2): M = m I, positive definite iff m > 0.

Without ``model.param_bounds`` the box every part of corral uses (the adaptive law's
projection, the derived margins, the set-membership and ``corral check``) is
:func:`default_box`: the nominal parameters +-50 % (a parameter whose nominal is zero gets
a tenth of the largest nominal's width), widened by ``model.nominal_noise`` so that it holds
every follower's nominal model, and halved as often as needed until the smallest eigenvalue of
M over its corners and every q is at least a quarter of the smallest one over the followers'
nominal spread (so the box never comes near a singular inertia).
Pure: the loader (:mod:`wire.scenario`) and :func:`plant.params.parameter_box` call it.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence

import numpy as np

__all__ = ["REL_HALF_WIDTH", "ZERO_SHARE", "EIG_SHARE", "min_inertia_det", "min_inertia_eig", "corners",
           "first_singular_corner", "nominal_spread", "default_box"]

#: half-width of the default box, relative to |nominal| per parameter
REL_HALF_WIDTH = 0.5
#: a parameter whose nominal is zero gets this share of the largest |nominal| as its relative scale
ZERO_SHARE = 0.1
#: the default box keeps at least this share of the nominal spread's smallest eigenvalue of M at every corner
EIG_SHARE = 0.25
#: cos q2 samples of the smallest eigenvalue (a quality measure of the box; Property 2 itself is closed form)
_COS = np.linspace(-1.0, 1.0, 201)
#: halvings of the relative width tried before the box is the nominal spread alone
_HALVINGS = 40


def min_inertia_det(kind: str, theta: Sequence[float]) -> float:
    """Smallest det M(q, theta) over every q, or -1 where M is not positive definite for some q.

    planar2: a3 (a1 - a3) - a2^2 when a3 > 0 (cos^2 q2 = 1); pointmass: m^2 when m > 0.
    A value > 0 means M(q, theta) is positive definite for every configuration q.
    """
    if kind == "planar2":
        a1, a2, a3 = (float(x) for x in theta)
        return a3 * (a1 - a3) - a2 * a2 if a3 > 0 else -1.0
    m = float(theta[0])
    return m * m if m > 0 else -1.0


def min_inertia_eig(kind: str, theta: Sequence[float]) -> float:
    """Smallest eigenvalue of M(q, theta) over q (planar2: on 201 values of cos q2), -1 if not PD."""
    if min_inertia_det(kind, theta) <= 0.0:
        return -1.0
    if kind != "planar2":
        return float(theta[0])
    a1, a2, a3 = (float(x) for x in theta)
    tr = a1 + 2.0 * a2 * _COS + a3
    det = a1 * a3 - a3 * a3 - a2 * a2 * _COS * _COS
    return float(np.min(0.5 * (tr - np.sqrt(np.maximum(tr * tr - 4.0 * det, 0.0)))))


def corners(box: np.ndarray | Sequence[Sequence[float]]) -> Iterator[tuple[float, ...]]:
    """Every corner of a (p, 2) box, lower bounds first."""
    return itertools.product(*[(float(lo), float(hi)) for lo, hi in box])


def first_singular_corner(kind: str, box: np.ndarray | Sequence[Sequence[float]]) -> tuple[float, ...] | None:
    """The first corner whose inertia is not positive definite for some q (None: Property 2 holds on the box)."""
    return next((c for c in corners(box) if min_inertia_det(kind, c) <= 0.0), None)


def _worst_eig(kind: str, box: np.ndarray) -> float:
    return min(min_inertia_eig(kind, c) for c in corners(box))


def nominal_spread(nominal: Sequence[float], noise: float) -> np.ndarray:
    """(p, 2) the box of every follower's nominal model: nominal +- nominal_noise per parameter."""
    c = np.asarray(nominal, dtype=float)
    return np.stack([c - noise, c + noise], axis=1)


def default_box(kind: str, nominal: Sequence[float], noise: float) -> np.ndarray:
    """(p, 2) the known box when a scenario gives no ``model.param_bounds`` (module docstring).

    Always contains :func:`nominal_spread`; every corner has a positive-definite inertia whenever
    the spread's corners have one (the loader refuses a scenario whose spread has not).
    """
    c = np.asarray(nominal, dtype=float)
    spread = nominal_spread(c, noise)
    ref = _worst_eig(kind, spread)
    if ref <= 0.0:
        return spread
    scale = np.maximum(np.abs(c), ZERO_SHARE * float(np.abs(c).max()))
    half = REL_HALF_WIDTH * scale
    for k in range(_HALVINGS):
        box = np.stack([spread[:, 0] - half / 2**k, spread[:, 1] + half / 2**k], axis=1)
        if _worst_eig(kind, box) >= EIG_SHARE * ref:
            return box
    return spread
