"""What a follower may know of its own parameters before the run: the nominal model (with
Section V's per-follower noise, seeded by ``run.seed``) and the known parameter box."""

from __future__ import annotations

import numpy as np

from wire.param_box import default_box
from wire.scenario import Scenario

__all__ = ["nominal_parameters", "parameter_box", "box_grid"]


def nominal_parameters(sc: Scenario) -> np.ndarray:
    """Nominal theta per follower: nominal_params + U(-noise, noise), seeded by run.seed."""
    rng = np.random.default_rng([int(sc.run.seed) & 0xFFFFFFFF, 0xA11CE])
    base = np.asarray(sc.model.nominal_params, dtype=float)
    noise = rng.uniform(-sc.model.nominal_noise, sc.model.nominal_noise, size=(len(sc.follower), base.size))
    # Section V adds the same delta_m to every parameter of one model: one draw per follower
    return base[None, :] + noise[:, :1]


def parameter_box(sc: Scenario, theta0: np.ndarray | None = None) -> np.ndarray:
    """(p, 2) the parameter box every follower knows: ``model.param_bounds``, else the default box.

    The default box (:func:`wire.param_box.default_box`) is one box for the whole scenario: the
    scenario's nominal parameters +-50 %, widened by ``model.nominal_noise`` so that it holds every
    follower's nominal model and shrunk until every corner's inertia is well positive definite.
    The same box serves the adaptive law's projection (12), the derived margins, the set-membership
    and ``corral check``; ``theta0`` (a follower's nominal) is accepted for the callers that pass it
    and lies inside the box by construction.
    """
    if sc.model.param_bounds is not None:
        return np.asarray(sc.model.param_bounds, dtype=float)
    return default_box(sc.model.kind, sc.model.nominal_params, sc.model.nominal_noise)


def box_grid(box: np.ndarray, points: int) -> np.ndarray:
    """(k, p) every combination of ``points`` evenly spaced values per axis of the (p, 2) box.

    A flat axis (lo == hi) gives its one value, not ``points`` copies: the grid sups over
    the box do not evaluate the same vector twice.  Rows in C order (the last axis fastest).
    """
    axes = [np.linspace(lo, hi, points) if hi > lo else np.array([lo]) for lo, hi in box]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)
