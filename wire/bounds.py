"""Pure bounds of a delay expression T(t) over a run: its rate |dT/dt| and its range.

The scenario loader checks Assumption 2 with :func:`rate_bound`; ``corral design``
and netem use both.  They live in ``wire`` because the loader needs them and
``wire`` imports nothing above it.
"""

from __future__ import annotations

import numpy as np

from .expr import Expr

__all__ = ["rate_bound", "value_bound"]


def _grid(duration_s: float, n_max: int = 4000) -> np.ndarray:
    n = max(2, min(n_max, int(duration_s / 0.05) + 1))
    return np.linspace(0.0, duration_s, n)


def rate_bound(expr: Expr, noise_s: float, noise_rate: float, duration_s: float) -> float:
    """Upper bound of |dT/dt| over [0, duration_s].

    The expression's derivative is sampled exactly (jets) on a grid of spacing
    h, and the gap between samples is covered by h/2 * max|T''|; the noise adds
    noise_s * noise_rate / 2.
    """
    ts = _grid(duration_s)
    h = float(ts[1] - ts[0])
    jets = expr.jet_array(ts)  # vectorised: the same jets as expr.jet point by point
    if not np.isfinite(jets).all():  # point by point: expr.jet names where it cannot be evaluated (ExprError)
        jets = np.array([expr.jet(float(t)) for t in ts]).T
    d1 = float(np.max(np.abs(jets[1])))
    d2 = float(np.max(np.abs(jets[2])))
    return d1 + 0.5 * h * d2 + 0.5 * noise_s * noise_rate


def value_bound(expr: Expr, noise_s: float, duration_s: float) -> tuple[float, float]:
    """(min, max) of the unclipped T(t) over [0, duration_s], grid plus derivative margin."""
    ts = _grid(duration_s)
    h = float(ts[1] - ts[0])
    vals = []
    d1 = 0.0
    for t in ts:
        v, a, _ = expr.jet(float(t))
        vals.append(v)
        d1 = max(d1, abs(a))
    margin = 0.5 * h * d1
    return min(vals) - margin, max(vals) + noise_s + margin
