"""phi and gamma of a scenario's delay classes: interval bound, cross-checked by sampling.

For class a the delay is T_a(t) = max(0, f_a(t) + delta_a(t)) with f_a the
expression of the file and delta_a in [0, noise_s] the seeded smooth noise of
:class:`netem.schedule.DelaySchedule`, whose rate is at most
noise_s * noise_rate / 2.  Hence, rigorously,

    sup T_a  <= max(0, sup f_a + noise_s),
    |T_a'|   <= sup |f_a'| + noise_s * noise_rate / 2   (a.e.; clipping at 0 only lowers it),

with sup f_a and sup |f_a'| from :func:`wire.interval.expr_bounds`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from netem.schedule import DelaySchedule
from wire.expr import Expr
from wire.scenario import Scenario

from wire.interval import expr_bounds

__all__ = ["ClassBound", "DelayBounds", "delay_bounds", "sample_class"]


@dataclass(frozen=True)
class ClassBound:
    """Bounds of one delay class.

    Attributes
    ----------
    name : str
        Class name (or ``class<i>``).
    phi, gamma : float
        Rigorous upper bounds of sup T_a and sup |T_a'| on [0, duration].
    phi_sampled, gamma_sampled : float
        The same quantities measured on the seeded schedule by dense sampling.
    expr_sup_lo : float
        Sampled sup of the expression alone (lower end of the interval bracket).
    """

    name: str
    phi: float
    gamma: float
    phi_sampled: float
    gamma_sampled: float
    expr_sup_lo: float


@dataclass(frozen=True)
class DelayBounds:
    """phi = max_a sup T_a and gamma = max_a sup |T_a'| of a scenario."""

    phi: float
    gamma: float
    phi_sampled: float
    gamma_sampled: float
    classes: tuple[ClassBound, ...]


def sample_class(sched: DelaySchedule, duration_s: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Times and clipped delays T(t) of a schedule on a uniform grid of step ``dt``."""
    ts = np.arange(0.0, duration_s + 0.5 * dt, dt)
    return ts, np.array([sched(float(t)) for t in ts])


def delay_bounds(sc: Scenario, sample_dt: float = 0.05, tol: float = 1e-4) -> DelayBounds:
    """Interval bounds of every delay class of a scenario, with a sampled cross-check.

    Parameters
    ----------
    sc : Scenario
        A validated scenario.
    sample_dt : float
        Step of the sampling cross-check (the seeded schedule of the run).
    tol : float
        Tolerance of the branch and bound.

    Returns
    -------
    DelayBounds
    """
    out = []
    dur = float(sc.run.duration_s)
    for ci, dc in enumerate(sc.delay_class):
        expr = Expr(dc.delay_s)
        eb = expr_bounds(expr, dur, tol)
        phi = max(0.0, eb["sup"] + dc.noise_s)
        gamma = eb["dsup"] + 0.5 * dc.noise_s * dc.noise_rate
        sched = DelaySchedule(expr, dc.noise_s, dc.noise_rate, sc.run.seed, ci)
        ts, T = sample_class(sched, dur, sample_dt)
        rate = np.abs(np.diff(T)) / np.diff(ts)
        out.append(
            ClassBound(
                name=dc.name or f"class{ci}",
                phi=phi,
                gamma=gamma,
                phi_sampled=float(T.max()),
                gamma_sampled=float(rate.max()) if rate.size else 0.0,
                expr_sup_lo=eb["sup_lo"],
            )
        )
    return DelayBounds(
        phi=max(c.phi for c in out),
        gamma=max(c.gamma for c in out),
        phi_sampled=max(c.phi_sampled for c in out),
        gamma_sampled=max(c.gamma_sampled for c in out),
        classes=tuple(out),
    )
