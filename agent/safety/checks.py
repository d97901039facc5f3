"""The pre-run check: margins at the reference motion, closed passages, feasibility.

The public entry is :func:`check_scenario` and docs/safety.md.
The margins are the ones the default filter uses (agent.safety.margins.row_margins at the
reference motion); the standoff of a barrier is where the derived row holds a
follower at rest (agent.safety.margins.standoff).  A passage is closed when the gap between
two danger sets is narrower than the two standoffs together.
"""

from __future__ import annotations

import math

import numpy as np

from agent.safety.margins import Passage, ScenarioCheck, model_bounds, row_margins, standoff
from agent.safety.reach import closure_reason, obstacle_paths, start_in_danger
from plant.models import make_model
from plant.motion import delay_bound, obstacle_motion
from plant.params import nominal_parameters, parameter_box
from wire.scenario import Scenario

#: time step of the reachability over-approximation (agent.safety.reach)
REACH_STEP_S = 1.0

__all__ = ["check_scenario", "reference_margins"]


def _nominals(sc: Scenario) -> np.ndarray:
    return nominal_parameters(sc)


def reference_margins(sc: Scenario) -> tuple[dict[str, float], np.ndarray, dict]:
    """Named margins at the reference motion, the standoff per barrier, and the raw bounds.

    The same numbers the default filter uses (agent.safety.margins.row_margins), for the worst
    follower (every follower's own nominal model against the box).
    """
    nominals = _nominals(sc)
    model = make_model(sc.model.kind)
    # the followers' own box (what the filter projects onto), never the true parameters
    box = parameter_box(sc)
    mb = model_bounds(model, box, nominals)
    mo = obstacle_motion(sc)
    T = sc.run.control_period_s
    a1, a0 = sc.safety.ecbf_alpha
    rm = row_margins(mb, sc, mo)
    so = standoff(rm, T, a1, a0)
    margins = {
        "observer_bound_N_max": float(rm.N.max()) if rm.N.size else 0.0,
        "jerk_bound_J_max_units_per_s3": float(rm.J.max()) if rm.J.size else 0.0,
        "sampling_margin_max": float((rm.J * (T + 0.5 * a1 * T * T)).max()) if rm.J.size else 0.0,
        "standoff_max_units": float(so.max()) if so.size else 0.0,
        "torque_sensitivity_W_per_torque": mb.W,
        "inverse_inertia_max": mb.minv_max,
        "reference_speed_units_per_s": rm.speed,
        "reference_accel_units_per_s2": rm.accel,
        "reference_torque_change_per_period": rm.dtau,
        "obstacle_speed_max_units_per_s": float(mo.speed.max()) if mo.speed.size else 0.0,
        "obstacle_accel_max_units_per_s2": float(mo.accel.max()) if mo.accel.size else 0.0,
        "delay_bound_phi_s": delay_bound(sc),
        "accel_authority_min_units_per_s2": mb.minv_min * sc.control.tau_max,
        "control_period_s": T,
    }
    return margins, so, {"mb": mb, "mo": mo, "rows": rm, "box": box}


def _fmt_con(sc: Scenario, j: int) -> str:
    con = sc.constraint[j]
    return con.name or f"c{j + 1}"


def check_scenario(sc: Scenario) -> ScenarioCheck:
    margins, standoff, raw = reference_margins(sc)
    no, nc = len(sc.obstacle), len(sc.constraint)
    ts = np.linspace(0.0, sc.run.duration_s, max(3, min(9001, int(sc.run.duration_s / 0.1) + 1)))
    paths = obstacle_paths(sc, ts)
    names = [ob.name or f"ob{ob.id}" for ob in sc.obstacle] + [_fmt_con(sc, j) for j in range(nc)]
    passages: list[Passage] = []
    notes: list[str] = []

    def add(i: int, j: int, gap: np.ndarray, mid: np.ndarray, static: bool) -> None:
        k = int(np.argmin(gap))
        need = float(standoff[i] + standoff[j])
        if gap[k] < need:
            at = f" at ({mid[k][0]:.1f}, {mid[k][1]:.1f})" if mid.shape[1] >= 2 else ""
            passages.append(Passage(f"{names[i]} / {names[j]}{at}", None if static else float(ts[k]), float(gap[k]), need))

    radii = np.array([ob.radius for ob in sc.obstacle])
    for i in range(no):
        for j in range(i + 1, no):
            diff = paths[i] - paths[j]
            dist = np.linalg.norm(diff, axis=1)
            gap = dist - radii[i] - radii[j]
            u = diff / np.maximum(dist, 1e-12)[:, None]
            mid = paths[j] + u * (radii[j] + 0.5 * gap)[:, None]
            add(i, j, gap, mid, bool(np.allclose(dist, dist[0])))
        for j in range(nc):
            a_unit, b_unit = sc.constraint[j].unit()
            u = np.asarray(a_unit, float)
            clear = b_unit - paths[i] @ u
            gap = clear - radii[i]
            mid = paths[i] + u[None] * (radii[i] + 0.5 * gap)[:, None]
            add(i, no + j, gap, mid, bool(np.allclose(clear, clear[0])))
    for i in range(nc):
        for j in range(i + 1, nc):
            (ui, bi), (uj, bj) = sc.constraint[i].unit(), sc.constraint[j].unit()
            if float(np.dot(ui, uj)) < -1.0 + 1e-9:  # opposite normals: a corridor
                gap = np.array([bi + bj])
                add(no + i, no + j, gap, np.full((1, sc.dof), np.nan), True)
    if sc.model.param_bounds is None:
        box = ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in raw["box"])
        notes.append(f"parameter box (no model.param_bounds: the default box of plant.params.parameter_box, "
                     f"the one the filter uses): [{box}]")
    impossible, reason = _feasibility(sc, margins, raw, standoff, notes)
    return ScenarioCheck(margins=margins, passages=passages, impossible=impossible, reason=reason, notes=notes)


def _feasibility(sc: Scenario, margins: dict[str, float], raw: dict, standoff: np.ndarray, notes: list[str]) -> tuple[bool, str]:
    """The reasons a scenario cannot be made safe by any filter of this kind."""
    mo = raw["mo"]
    no = len(sc.obstacle)
    # 1. a follower that starts in a danger set
    why = start_in_danger(sc)
    if why is not None:
        return True, why
    # 2. an obstacle that accelerates faster than any follower can (worst model of the box)
    a_f = margins["accel_authority_min_units_per_s2"]
    if no and float(mo.accel.max()) >= a_f:
        i = int(np.argmax(mo.accel))
        return True, (f"{sc.obstacle[i].name or f'ob{sc.obstacle[i].id}'} accelerates at {mo.accel[i]:.3g} "
                      f">= the smallest follower authority {a_f:.3g} (tau_max / largest inertia of the box)")
    # 3. a follower whose reachable free space closes (agent.safety.reach: a bound on its speed from rest)
    mb = raw["mb"]
    why = closure_reason(sc, (math.sqrt(2.0) * sc.control.tau_max + mb.G0) * mb.minv_max, mo.speed, REACH_STEP_S)
    if why is not None:
        return True, why
    p0 = obstacle_paths(sc, np.zeros(1))[:, 0, :]
    # 4. a start inside the inflated set is allowed but noted
    for fo in sc.follower:
        q0 = np.asarray(fo.q0, float)
        for i, ob in enumerate(sc.obstacle):
            h = float(np.linalg.norm(q0 - p0[i]) - ob.radius)
            if h < standoff[i]:
                notes.append(f"follower {fo.id} starts {h:.3g} from {ob.name or f'ob{ob.id}'}, inside its standoff {standoff[i]:.3g}")
    return False, ""
