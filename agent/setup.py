"""Build each follower's :class:`FollowerSpec` from a validated scenario.

Only what a follower may know goes in: its nominal parameters (with the
per-follower noise of Section V), the known parameter box, its in-neighbours,
gains and the safe-set geometry.  The true parameters stay with the world.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wire.scenario import Scenario

from .barriers import Geometry
from .controller import FollowerSpec, Gains
from .filters import params_from_safety
from .margins import model_bounds, obstacle_motion, row_margins, standoff
from .squeeze import squeeze_horizon
from .obcbf import DerivedMargins, ObCbfParams, PairParams
from .models import make_model

__all__ = ["nominal_parameters", "follower_specs", "geometry_of"]


def nominal_parameters(sc: Scenario) -> np.ndarray:
    """Nominal theta per follower: nominal_params + U(-noise, noise), seeded by run.seed."""
    rng = np.random.default_rng([int(sc.run.seed) & 0xFFFFFFFF, 0xA11CE])
    base = np.asarray(sc.model.nominal_params, dtype=float)
    noise = rng.uniform(-sc.model.nominal_noise, sc.model.nominal_noise, size=(len(sc.follower), base.size))
    # Section V adds the same delta_m to every parameter of one model: one draw per follower
    return base[None, :] + noise[:, :1]


def geometry_of(sc: Scenario) -> Geometry:
    d = sc.dof
    return Geometry(
        radii=np.array([ob.radius for ob in sc.obstacle], dtype=float),
        con_a=np.array([c.a for c in sc.constraint], dtype=float).reshape(-1, d),
        con_b=np.array([c.b for c in sc.constraint], dtype=float),
    )


def _bounds(sc: Scenario, theta0: np.ndarray) -> np.ndarray:
    if sc.model.param_bounds is not None:
        return np.asarray(sc.model.param_bounds, dtype=float)
    # without known bounds the projection is a loose box around the nominal model
    return np.stack([theta0 - 10.0 * np.abs(theta0) - 1.0, theta0 + 10.0 * np.abs(theta0) + 1.0], axis=1)


def follower_specs(sc: Scenario) -> list[FollowerSpec]:
    model = make_model(sc.model.kind)
    thetas = nominal_parameters(sc)
    c, s = sc.control, sc.safety
    gains = Gains(sigma=c.sigma, lam=c.lam, K=c.K, Xi=c.Xi, tau_max=c.tau_max)
    safety = params_from_safety(s)  # the variant's own parameter struct
    geom = geometry_of(sc)
    leaders = frozenset(sc.leader_ids)
    inn: dict[int, list[int]] = {f.id: [] for f in sc.follower}
    for dc in sc.delay_class:
        for src, dst in dc.edges:
            inn[dst].append(src)
    derive = isinstance(safety, ObCbfParams) and s.margins == "derived" and s.barrier == "ecbf"
    motion = obstacle_motion(sc) if derive else None
    if derive and sc.safety.k1 is None:
        safety = dataclasses.replace(safety, k1=1.0 / sc.run.control_period_s)  # deadbeat observer
    specs = []
    for i, fo in enumerate(sc.follower):
        theta0 = thetas[i]
        if derive:
            # each follower's own nominal model against the known box: what it may know
            mb = model_bounds(model, _bounds(sc, theta0), theta0[None, :])
            assert motion is not None
            rm = row_margins(mb, sc, motion)
            sweep = needed = None
            if s.squeeze and sc.obstacle:
                so = standoff(rm, sc.run.control_period_s, *s.ecbf_alpha)
                sweep = np.array([squeeze_horizon(ob.radius, float(so[k]), mb.minv_min * c.tau_max)
                                  if motion.speed[k] > 0 else 0.0 for k, ob in enumerate(sc.obstacle)])
                no = len(sc.obstacle)
                needed = so[:no, None] + so[None, no:]
            pairs = None
            if s.agent_radius > 0:
                vmax = s.speed_max if s.speed_max > 0 else 4.0 * rm.speed
                followers = set(sc.follower_ids)
                nbrs = tuple(n for n in sorted(inn[fo.id]) if n in followers)
                pairs = PairParams(distance=2.0 * s.agent_radius, speed_max=vmax, neighbours=nbrs)
            safety = dataclasses.replace(safety, derived=DerivedMargins(mb, rm, sweep, needed, motion.speed, pairs,
                                                                        deadlock=s.deadlock))
        specs.append(
            FollowerSpec(
                agent_id=fo.id,
                model=model,
                theta0=theta0,
                theta_bounds=_bounds(sc, theta0),
                neighbors=tuple(sorted(inn[fo.id])),
                leader_ids=leaders,
                gains=gains,
                safety=safety,
                geometry=geom,
                dt=sc.run.control_period_s,
                v0=np.zeros(sc.dof),
            )
        )
    return specs
