"""Whether the world may go on holding a follower's stale command, or must brake now.

In real time the world integrates each period with the latest command of every
follower (zero-order hold).  A command is the safety filter's answer for *its* period:
the QP's sampling margin covers one period under that torque, not more.  A follower
whose commands arrive late (a starved machine, a paused process) driven by its last
torque for up to the watchdog's ``CMD_TIMEOUT_TICKS`` can enter an obstacle (a 1 h soak
on an overloaded machine shows it).

:class:`HoldGuard` is the world's rule for a stale command (one period old or more),
decided again at every tick: hold it for one more period only if braking from wherever
that period can take the plant still stops it before every barrier; else brake now
(``tau = clip(-K dq, +-tau_max)``, the supervision's safe behaviour).  By induction the
brake, whenever it takes over, starts from a state it can stop from.  With clearance h
(:func:`plant.barriers.distance_terms`: distance units, |grad h| = 1), approach speed
v = max(0, -h') and the control period T::

    reach = v T + a T^2 / 2 + max(v'^2 - v_s^2, 0) / (2 b) + min(v', v_s) / (K minv_min),   v' = |dq| + a T

the distance covered during the held period at the worst acceleration
``a = minv_max (|tau_held| + C2 |dq|^2 + G0) + a_obstacle``, then while the brake is
saturated (above v_s = tau_max / K) at the worst deceleration
``b = minv_min tau_max - minv_max (C2 |dq|^2 + G0)``, then in its linear part (speed
decaying at the rate K minv_min at least; the velocity-quadratic and gravity drift is
neglected there, where the speed is below v_s -- which is not safe where gravity or a constant
force G0 > 0 acts: under ``-K dq`` the plant then drifts at up to G0 / K instead of stopping;
there is a generated scenario where the brake, not the held command,
put a follower into a rock).  The sups and infs are those of
:func:`plant_bounds` over the scenario's parameter box; if b <= 0 the brake
cannot be shown to stop the plant and a stale command is never held.  Far from every
barrier the hold stays (a late command costs nothing there, up to the watchdog's bound);
near one the world brakes at the first missed period -- where the box has no gravity or constant
force (G0 = 0); with G0 > 0 the brake does not stop the plant (below) and the guard holds.  Only the true state the world
measures, the torque it applies and what the scenario states go in: no tuning.  It cannot
help against an obstacle that runs into a braked plant (no fallback without a controller can).
"""

from __future__ import annotations

import math

import numpy as np

from plant.barriers import Geometry, distance_terms
from plant.models import ELModel, make_model
from plant.motion import obstacle_motion
from wire.scenario import Scenario

from .brake import Brake

__all__ = ["HoldGuard", "plant_bounds"]

_Q_GRID = 73  # configurations q2 in [0, 2 pi) (planar2: M depends on q2 only), as agent.safety.margins
_PARAM_POINTS = 5  # grid points per parameter axis of the box (its vertices included)
_DIRS = 36  # unit velocity directions (|C(q, u) u| is even in u: half a circle would do)


def plant_bounds(model: ELModel, box: np.ndarray) -> tuple[float, float, float, float]:
    """(sup ||M^-1||, inf sigma_min(M^-1), sup |C(q, u) u| over |u| = 1, sup |G|) over the box and configurations.

    The same grid sups as :func:`agent.safety.margins.model_bounds` (whose ``minv_max, minv_min, C2, G0``
    these are; ``tests/unit/world/test_hold.py`` checks they agree) without the nominal models'
    error terms the world does not need, so the world starts in a tenth of the time.
    """
    axes = [np.linspace(lo, hi, _PARAM_POINTS) if hi > lo else np.array([lo]) for lo, hi in box]
    grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    ang = np.linspace(0.0, 2.0 * np.pi, 2 * _DIRS, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    qs = np.linspace(0.0, 2.0 * np.pi, _Q_GRID, endpoint=False) if model.name == "planar2" else np.zeros(1)
    minv_max, minv_min, c2, g0 = 0.0, math.inf, 0.0, 0.0
    for q2 in qs:
        q = np.array([0.0, q2])
        minv, h0 = model.minv_h_many(q, np.zeros(2), grid)
        sv = np.linalg.svd(minv, compute_uv=False)
        minv_max, minv_min = max(minv_max, float(sv.max())), min(minv_min, float(sv.min()))
        g0 = max(g0, float(np.linalg.norm(h0, axis=1).max()))
        for u in dirs:
            c2 = max(c2, float(np.linalg.norm(model.minv_h_many(q, u, grid)[1] - h0, axis=1).max()))
    return minv_max, minv_min, c2, g0


class HoldGuard:
    """The world's stale-command rule (see the module docstring).

    Parameters
    ----------
    sc : Scenario
        The run's scenario: model and parameter box, ``tau_max``, obstacles' paths, control period.
    geom : Geometry
        The barriers (obstacles, then half-planes).
    """

    def __init__(self, sc: Scenario, geom: Geometry, brake: Brake | None = None) -> None:
        model = make_model(sc.model.kind)
        truth = np.asarray(sc.model.true_params, dtype=float)
        box = np.asarray(sc.model.param_bounds, dtype=float) if sc.model.param_bounds is not None \
            else np.stack([truth, truth], axis=1)  # no box stated: the plant the world integrates
        self.minv_max, self.minv_min, self.C2, self.G0 = plant_bounds(model, box)
        self.tau_max = float(sc.control.tau_max)
        self.K = float(sc.control.K)
        self.d = sc.dof
        self.geom = geom
        nc = geom.n_barriers - geom.radii.shape[0]
        self.ob_accel = np.concatenate([obstacle_motion(sc).accel, np.zeros(nc)]) if sc.obstacle else np.zeros(nc)
        self.period_s = sc.run.control_period_s
        self.brake = brake if brake is not None else Brake(sc)

    def reach(self, q: np.ndarray, dq: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray],
              tau: np.ndarray) -> np.ndarray:
        """Per barrier: how far the clearance can fall in one more period under the held torque ``tau``
        and then under the brake (inf where the brake cannot be shown to stop the plant)."""
        _, hd, _, _ = distance_terms(q, dq, *ob, self.geom)
        v2 = float(dq @ dq)
        drift = self.C2 * v2 + self.G0
        tau_norm = float(np.linalg.norm(np.clip(tau, -self.tau_max, self.tau_max)))  # the actuators saturate
        a = self.minv_max * (tau_norm + drift) + self.ob_accel
        b = self.minv_min * self.tau_max - self.minv_max * drift
        H = self.period_s
        v = np.maximum(-hd, 0.0)
        if b <= 0.0 or self.K <= 0.0:
            return np.full_like(v, np.inf)
        v1 = math.sqrt(v2) + a * H  # the speed when the brake takes over (its path bounds the normal motion)
        if self.brake.inertial:  # world.brake: the energy bound of the brake along the velocity
            return v * H + 0.5 * a * H * H + self.brake.stopping_distance(float(np.max(v1)))
        v_s = self.tau_max / self.K  # below it the brake -K dq is not saturated
        return (v * H + 0.5 * a * H * H + np.maximum(v1 * v1 - v_s * v_s, 0.0) / (2.0 * b)
                + np.minimum(v1, v_s) / (self.K * self.minv_min))

    def may_hold(self, q: np.ndarray, dq: np.ndarray, ob: tuple[np.ndarray, np.ndarray, np.ndarray],
                 tau: np.ndarray) -> bool:
        """Whether the stale torque ``tau`` may drive the plant at (q, dq) for one more period."""
        if self.geom.n_barriers == 0 or self.G0 > 0.0:
            # with gravity or a constant force in the box the brake -K dq is not a stopping law: the plant
            # drifts at up to G0 / K under it, pulled by the very force the follower's last torque was
            # compensating (its observer measured it).  Neither is provably safe there; the held torque is
            # the better one (in a generated scenario two brake periods put a generated scenario's
            # follower 0.015 into a rock, three held periods kept it out), and the watchdog still brakes
            # after CMD_TIMEOUT_TICKS.
            return True
        h = distance_terms(q, dq, *ob, self.geom)[0]
        return bool(np.all(h > self.reach(q, dq, ob, tau)))
