"""Build each follower's :class:`FollowerSpec` from a validated scenario.

Only what a follower may know goes in: its nominal parameters (with the
per-follower noise of Section V), the known parameter box, its in-neighbours,
gains and the safe-set geometry.  The true parameters stay with the world.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agent.safety.filters import params_from_safety
from agent.safety.margins import ModelBounds, model_bounds, model_bounds_each, row_margins, speed_table
from agent.safety.obcbf import DerivedMargins, ObCbfParams
from agent.law.reference_controller import ReferenceParams
from agent.safety.certificate import ReferenceParts, reference_parts
from agent.safety.committed import CommittedPlanner
from agent.spec import FollowerSpec, Gains
from plant.barriers import geometry_of
from plant.models import make_model
from plant.motion import obstacle_motion
from plant.params import nominal_parameters, parameter_box
from wire.scenario import Scenario

__all__ = ["follower_specs"]


def _reference_params(parts: ReferenceParts, i: int) -> ReferenceParams:
    """Follower ``i``'s parts of the ``reference`` filter: its gains, the certified radius, its planner."""
    env, havens, plan = parts.env, parts.havens, parts.plan
    return ReferenceParams(gains=parts.gains[i], rho=parts.rho, theta_c=parts.centres[i],
                           planner=lambda: CommittedPlanner(env, havens, plan))


def follower_specs(sc: Scenario, only: int | None = None) -> list[FollowerSpec]:
    """Every follower's spec, in scenario order; ``only``: just the follower at that index (a
    process that hosts one follower does not derive the others' margins)."""
    model = make_model(sc.model.kind)
    thetas = nominal_parameters(sc)
    c, s = sc.control, sc.safety
    gains = Gains(sigma=c.sigma, lam=c.lam, K=c.K, Xi=c.Xi, tau_max=c.tau_max)
    safety = params_from_safety(s) if s.filter != "reference" else None  # the variant's own parameter struct
    geom = geometry_of(sc)
    leaders = frozenset(sc.leader_ids)
    inn: dict[int, list[int]] = {f.id: [] for f in sc.follower}
    for dc in sc.delay_class:
        for src, dst in dc.edges:
            inn[dst].append(src)
    derive = isinstance(safety, ObCbfParams) and s.obcbf.margins == "derived" and s.barrier == "ecbf"
    motion = obstacle_motion(sc) if derive else None
    if derive and s.obcbf.k1 is None:
        safety = dataclasses.replace(safety, k1=1.0 / sc.run.control_period_s)  # deadbeat observer
    each: dict[int, ModelBounds] = {}
    if derive and sc.model.param_bounds is not None:
        # one box for every follower: the grid sups of all the nominal models in one pass (the same
        # numbers as one model_bounds call per follower, at a fraction of the start-up)
        idx = list(range(len(sc.follower))) if only is None else [only]
        each = dict(zip(idx, model_bounds_each(model, parameter_box(sc, thetas[0]), thetas[idx])))
    parts = reference_parts(sc) if s.filter == "reference" else None
    specs = []
    for i, fo in enumerate(sc.follower):
        if only is not None and i != only:
            continue
        theta0 = thetas[i]
        if parts is not None:
            safety = _reference_params(parts, i)
        if derive:
            # each follower's own nominal model against the known box: what it may know
            mb = each[i] if i in each else model_bounds(model, parameter_box(sc, theta0), theta0[None, :])
            assert motion is not None
            rm = row_margins(mb, sc, motion)
            # margins at the follower's own speed only where the model error has no velocity-dependent
            # part (Coriolis, dE/dq): with it the margins grow like |dq|^3 and feed the speed (docs/safety.md)
            at_speed = s.obcbf.speed_margins and mb.B2 == 0.0 and mb.dB3 == 0.0 and mb.dE2 == 0.0
            speeds, N_tab, J_tab = speed_table(mb, sc, motion) if at_speed else (None, None, None)
            safety = dataclasses.replace(safety, derived=DerivedMargins(
                mb, rm, motion.speed, speeds=speeds, N_table=N_tab, J_table=J_tab, set_membership=s.obcbf.set_membership))
        specs.append(
            FollowerSpec(
                agent_id=fo.id,
                model=model,
                theta0=theta0,
                theta_bounds=parameter_box(sc, theta0),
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
