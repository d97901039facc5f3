"""Build each follower's :class:`FollowerSpec` from a validated scenario.

Only what a follower may know goes in: its nominal parameters (with the
per-follower noise of Section V), the known parameter box, its in-neighbours,
gains and the safe-set geometry.  The true parameters stay with the world.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from agent.safety.backup import BACKUP_SHARE, BackupParams, backup_horizon
from agent.safety.filters import params_from_safety
from agent.safety.haven import HavenParams, haven_horizon
from agent.safety.margins import (
    ModelBounds,
    RowMargins,
    model_bounds,
    model_bounds_each,
    row_margins,
    speed_table,
    standoff,
)
from agent.safety.obcbf import DerivedMargins, ObCbfParams, PairParams
from agent.safety.squeeze import ESCAPE_SHARE, squeeze_horizon, squeeze_times
from agent.spec import FollowerSpec, Gains
from plant.barriers import geometry_of
from plant.models import make_model
from plant.motion import MotionBounds, obstacle_motion
from plant.params import nominal_parameters, parameter_box
from wire.scenario import Scenario

__all__ = ["follower_specs"]


#: grid step of the squeeze mask (agent.safety.squeeze.squeeze_times)
MASK_STEP_S = 0.1


def _paths(sc: Scenario) -> np.ndarray:
    """(no, n, 2) obstacle centres on the mask's grid over the run."""
    from wire.expr import Expr

    ts = MASK_STEP_S * np.arange(int(sc.run.duration_s / MASK_STEP_S) + 2)
    return np.stack([np.stack([Expr(e).jet_array(ts)[0] for e in ob.position], axis=1) for ob in sc.obstacle])


def _walls(sc: Scenario) -> list[tuple[float, float, float]]:
    out = []
    for c in sc.constraint:
        (ax, ay), b = c.unit()
        out.append((ax, ay, b))
    return out


def _backup_params(sc: Scenario, mb: ModelBounds, rm: RowMargins, motion: MotionBounds) -> BackupParams | None:
    """The backup rows' constants (agent.safety.backup): acceleration, horizon, gain, the obstacles' bounds."""
    moving = motion.speed > 0.0
    if not moving.any():
        return None
    T = sc.run.control_period_s
    a1, a0 = sc.safety.ecbf_alpha
    so = standoff(rm, T, a1, a0)
    no = len(sc.obstacle)
    accel = BACKUP_SHARE * mb.minv_min * sc.control.tau_max
    radii = np.array([ob.radius for ob in sc.obstacle])
    dist = float(radii[moving].max()) + float(so.max())
    # the slower pole of the ECBF (real poles): the rows decay like the ECBF's clearance does
    gamma = 0.5 * (a1 - math.sqrt(max(a1 * a1 - 4.0 * a0, 0.0)))
    return BackupParams(accel=accel, horizon_s=backup_horizon(dist, accel), gamma=gamma, jerk=motion.jerk,
                        ob_speed=motion.speed, ob_accel=motion.accel, moving=moving,
                        accel_margin=float(rm.N[:no].max()))


def _haven_params(sc: Scenario, mb: ModelBounds, rm: RowMargins, motion: MotionBounds, so: np.ndarray | None,
                  speeds: np.ndarray | None) -> HavenParams | None:
    """The haven search's constants (agent.safety.haven): None without moving obstacles or standoffs, or in 3-D."""
    moving = motion.speed > 0.0
    if so is None or sc.dof != 2 or not sc.obstacle or not moving.any():
        return None
    radii = np.array([ob.radius for ob in sc.obstacle])
    v_cap = float(speeds[-1]) if speeds is not None else float(rm.speed)  # what the margins cover
    if v_cap <= 0.0:
        return None
    return HavenParams(radii=radii, moving=moving, walls=tuple(_walls(sc)), standoffs=so, jerk=motion.jerk,
                       v_cap=v_cap, a_max=ESCAPE_SHARE * mb.minv_min * sc.control.tau_max,
                       horizon_s=haven_horizon(radii, moving, v_cap), period_s=sc.run.control_period_s)


def follower_specs(sc: Scenario, only: int | None = None) -> list[FollowerSpec]:
    """Every follower's spec, in scenario order; ``only``: just the follower at that index (a
    process that hosts one follower does not derive the others' margins)."""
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
    paths = _paths(sc) if derive and s.squeeze and sc.obstacle and sc.dof == 2 else None
    if derive and sc.safety.k1 is None:
        safety = dataclasses.replace(safety, k1=1.0 / sc.run.control_period_s)  # deadbeat observer
    each: dict[int, ModelBounds] = {}
    if derive and sc.model.param_bounds is not None:
        # one box for every follower: the grid sups of all the nominal models in one pass (the same
        # numbers as one model_bounds call per follower, at a fraction of the start-up)
        idx = list(range(len(sc.follower))) if only is None else [only]
        each = dict(zip(idx, model_bounds_each(model, parameter_box(sc, thetas[0]), thetas[idx])))
    specs = []
    for i, fo in enumerate(sc.follower):
        if only is not None and i != only:
            continue
        theta0 = thetas[i]
        if derive:
            # each follower's own nominal model against the known box: what it may know
            mb = each[i] if i in each else model_bounds(model, parameter_box(sc, theta0), theta0[None, :])
            assert motion is not None
            rm = row_margins(mb, sc, motion)
            # margins at the follower's own speed only where the model error has no velocity-dependent
            # part (Coriolis, dE/dq): with it the margins grow like |dq|^3 and feed the speed (docs/safety.md)
            at_speed = s.speed_margins and mb.B2 == 0.0 and mb.dB3 == 0.0 and mb.dE2 == 0.0
            speeds, N_tab, J_tab = speed_table(mb, sc, motion) if at_speed else (None, None, None)
            sweep = needed = needed_ob = mask = so = None
            if s.squeeze and sc.obstacle:
                so = standoff(rm, sc.run.control_period_s, *s.ecbf_alpha)
                sweep = np.array([squeeze_horizon(ob.radius, float(so[k]), mb.minv_min * c.tau_max)
                                  if motion.speed[k] > 0 else 0.0 for k, ob in enumerate(sc.obstacle)])
                no = len(sc.obstacle)
                needed = so[:no, None] + so[None, no:]
                needed_ob = so[:no, None] + so[None, :no] if s.squeeze_obstacles else None
                if paths is not None:
                    mask = squeeze_times(paths, np.array([ob.radius for ob in sc.obstacle]), _walls(sc), sweep,
                                         motion.speed > 0, motion.speed, needed, needed_ob, MASK_STEP_S)
            pairs = None
            if s.agent_radius > 0:
                vmax = s.speed_max if s.speed_max > 0 else 4.0 * rm.speed
                followers = set(sc.follower_ids)
                nbrs = tuple(n for n in sorted(inn[fo.id]) if n in followers)
                pairs = PairParams(distance=2.0 * s.agent_radius, speed_max=vmax, neighbours=nbrs)
            backup = _backup_params(sc, mb, rm, motion) if s.backup and sc.obstacle and sc.dof == 2 else None
            safety = dataclasses.replace(safety, derived=DerivedMargins(
                mb, rm, sweep, needed, motion.speed, pairs, deadlock=s.deadlock, backup=backup,
                squeeze_needed_ob=needed_ob, squeeze_mask=mask, squeeze_step_s=MASK_STEP_S,
                speeds=speeds, N_table=N_tab, J_table=J_tab, set_membership=s.set_membership,
                standoffs=so, pinch=s.pinch, haven=_haven_params(sc, mb, rm, motion, so, speeds)
                if s.haven else None))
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
