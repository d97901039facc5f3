"""Havens: leave a pocket that moving obstacles will close, before it closes.

The pinch escape (agent.safety.pinch) reacts to two barriers that close on a follower
within the squeeze horizon, a few seconds.  A pocket of three barriers closes
slower than that and leaves no way out once it is seen that way: the campaign's
gen-0035 holds a follower on a rock at 0.05 units/s while one mover emerges from
the rock beside it and another comes down on it; 15 s later both ways along
every gap are shut (docs/campaign.md).  The way out has to start when the
follower is first held there.

This is a short-horizon plan over the obstacles' predicted paths (the
"predictive check of the held motion" that Gurriet et al. 2018 and Chen,
Jankovic, Santillo, Ames 2021 make into backup sets; here a search, not a row):

* **Trigger** (every ``CHECK_STEPS`` steps): the follower is near a barrier
  (clearance below twice its buffer, so it cannot simply be pushed that way)
  and staying where it is would let a moving obstacle come within its buffer
  in the next ``H`` seconds.
* **Prediction**: each obstacle moves with its measured velocity and
  acceleration, ``p + v tau + a tau^2 / 2``, its radius grown by the jerk bound
  ``j tau^3 / 6`` (the scenario's motion bounds), so the prediction errs wide.
* **Plan**: candidate straight paths at the margins' speed cap ``v_cap`` (the
  speed the derived rows cover, as for the detour and the pinch escape) to a
  point at distance L in one of 16 directions, then a stop there until ``H``.
  A path is safe when no barrier's clearance along it, at the predicted
  positions, falls below ``min(now, buffer)``; the shortest safe one is taken,
  the one most along the nominal's acceleration among equals.
* **Go and wait**: while a haven is held, the nominal torque is replaced by the
  one that tracks it (velocity toward it, at most ``v_cap``, acceleration at
  most ``a_max``); the QP filters it as any nominal.  The plan is re-checked
  every ``CHECK_STEPS`` steps and re-made when its path is no longer safe; the
  haven is left when the point that triggered it is no longer threatened within
  ``H``.

Nothing here is a guarantee: the QP's rows are.  This chooses a nominal the
rows can keep safe.  ``H = min(H_MAX_S, D / v_cap)``, D the largest moving
obstacle's diameter: the time the follower needs to get out of such an
obstacle's way at its speed cap; prediction by extrapolation is not trusted
beyond ``H_MAX_S``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["CHECK_STEPS", "HavenEscape", "HavenParams", "haven_horizon"]

CHECK_STEPS = 5  # re-check the threat and the plan every 5 control periods (0.1 s at 50 Hz)
H_MAX_S = 20.0  # no prediction beyond this: the obstacles' paths are extrapolated
TAU_STEP_S = 0.25  # the predicted paths are checked every 0.25 s
DIRECTIONS = 16
LENGTH_SHARES = (0.125, 0.25, 0.5, 0.75, 1.0)  # candidate lengths, in shares of v_cap H
ESCAPE_GAIN = 2.0  # 1/s: the velocity loop (as agent.safety.pinch)
PUSH_POINTS = 8  # points along a mover's push checked against the other barriers
INTEGRAL_GAIN = ESCAPE_GAIN ** 2 / 4.0  # 1/s^2: with ESCAPE_GAIN, a critically damped velocity loop
POSITION_GAIN = 1.0  # 1/s: the speed toward the haven is min(v_cap, POSITION_GAIN * distance)


@dataclass(frozen=True)
class HavenParams:
    """The constants of the haven search, derived from the scenario (agent.setup)."""

    radii: np.ndarray  # (no,) obstacle radii
    moving: np.ndarray  # (no,) bool
    walls: tuple[tuple[float, float, float], ...]  # unit normal (ux, uy) and offset b: ux x + uy y <= b
    standoffs: np.ndarray  # (no + nc,) where the derived rows hold a follower at rest
    jerk: np.ndarray  # (no,) jerk bound of each obstacle
    v_cap: float  # the speed the margins cover
    a_max: float  # the largest acceleration the haven may ask for
    horizon_s: float
    period_s: float = 0.02  # the control period (the velocity loop's integrator)


def _clip(x: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.hypot(x[0], x[1]))
    return x * (limit / n) if n > limit else x


def haven_horizon(radii: np.ndarray, moving: np.ndarray, v_cap: float) -> float:
    """``min(H_MAX_S, D / v_cap)`` with D the largest moving obstacle's diameter (0 when none moves)."""
    if not np.any(moving) or v_cap <= 0.0:
        return 0.0
    return float(min(H_MAX_S, 2.0 * float(np.max(radii[moving])) / v_cap))


class HavenEscape:
    """Per follower (d = 2): detect a closing pocket, plan a haven, track it until the pocket is gone."""

    def __init__(self, p: HavenParams) -> None:
        self.p = p
        no = len(p.radii)
        self.no = no
        self.taus = np.arange(0.0, p.horizon_s + 1e-9, TAU_STEP_S)
        so = np.asarray(p.standoffs, dtype=float)
        # the buffer a plan keeps from barrier k: the rows' standoff and the velocity loop's lag (between
        # two barriers, the pocket test asks for both buffers)
        self.buffer = so + p.v_cap / ESCAPE_GAIN
        self.grow = np.asarray(p.jerk, dtype=float)[None, :] * self.taus[:, None] ** 3 / 6.0  # (nt, no)
        ang = 2.0 * math.pi * np.arange(DIRECTIONS) / DIRECTIONS
        units = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        lengths = p.v_cap * p.horizon_s * np.asarray(LENGTH_SHARES)
        self.cand_u = np.repeat(units, len(lengths), axis=0)  # (nc, 2)
        self.cand_L = np.tile(lengths, DIRECTIONS)  # (nc,)
        # along each candidate: the distance travelled at each predicted time (nc, nt)
        self.cand_s = np.minimum(p.v_cap * self.taus[None, :], self.cand_L[:, None])
        self.wall_u = np.array([w[:2] for w in p.walls], dtype=float).reshape(-1, 2)
        self.wall_b = np.array([w[2] for w in p.walls], dtype=float)
        self.moving_rows = np.concatenate([np.asarray(p.moving, dtype=bool), np.zeros(len(p.walls), dtype=bool)])
        self.steps = 0
        self.haven: np.ndarray | None = None  # the point being tracked
        self.threat: np.ndarray | None = None  # where the follower was when the pocket was seen
        self.count = 0  # havens planned (diagnostics)
        self.integral = np.zeros(2)  # the velocity loop's integral term
        self.returning = False  # back from a haven, a barrier still near: the nominal's way at v_cap

    @property
    def active(self) -> bool:
        """A haven is held or the follower is on its way back from one (the nominal is replaced)."""
        return self.haven is not None or self.returning

    # -- prediction ---------------------------------------------------------------------
    def _predicted(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(nt, no, 2) the obstacles' centres at the predicted times."""
        t = self.taus[:, None, None]
        return p[None] + v[None] * t + 0.5 * a[None] * t * t

    def _clearances(self, x: np.ndarray, pred: np.ndarray, grow: np.ndarray | None = None) -> np.ndarray:
        """(..., nt, no + nc) clearances of points x (..., nt, 2) against the predicted barriers
        (``pred`` (nt, no, 2) and their growth ``grow`` (nt, no), default: over the whole horizon)."""
        d = np.sqrt(((x[..., None, :] - pred) ** 2).sum(axis=-1)) - self.p.radii - (self.grow if grow is None else grow)
        if not self.wall_b.size:
            return d
        w = self.wall_b - x @ self.wall_u.T
        return np.concatenate([d, w], axis=-1)

    def _now(self, q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(no + nc,) the clearances at q now."""
        d = np.sqrt(((q[None] - p) ** 2).sum(axis=1)) - self.p.radii
        return np.concatenate([d, self.wall_b - self.wall_u @ q])

    def threatened(self, x: np.ndarray, h_now: np.ndarray, pred: np.ndarray) -> bool:
        """Would a moving obstacle come within its buffer of the point x, standing still, within H?"""
        h = self._clearances(np.broadcast_to(x, (self.taus.size, 2)), pred)[:, :self.no][:, self.p.moving]
        floor = np.minimum(h_now[:self.no], self.buffer[:self.no])[self.p.moving]
        return bool((h < floor - 1e-9).any())

    def pocket(self, x: np.ndarray, h_now: np.ndarray, pred: np.ndarray) -> bool:
        """Would the mover that comes deepest into the buffer of the point x push it into another barrier?

        A mover that only pushes the follower into free space is the rows' business (they push it
        off); a pocket is where the push, along the mover's normal at the time of its deepest
        intrusion and as far as that intrusion, runs into another barrier's buffer."""
        h = self._clearances(np.broadcast_to(x, (self.taus.size, 2)), pred)  # (nt, no + nc)
        floor = np.minimum(h_now, self.buffer)
        deficit = np.where(self.moving_rows, floor - h, -np.inf)
        j, i = np.unravel_index(int(np.argmax(deficit)), deficit.shape)
        depth = float(deficit[j, i])
        if depth <= 1e-9:
            return False
        away = x - pred[j, i]
        n = away / max(float(np.hypot(away[0], away[1])), 1e-12)
        pushed = x[None] + np.linspace(0.0, depth, PUSH_POINTS)[:, None] * n  # (k, 2) along the push
        # (k, no + nc): the pushed points' clearances at that time
        hk = self._clearances(pushed[:, None, :], pred[j:j + 1], self.grow[j:j + 1])[:, 0, :]
        others = np.ones(hk.shape[1], dtype=bool)
        others[i] = False
        return bool((hk[:, others] < floor[others] - 1e-9).any())

    def _path_safe(self, q: np.ndarray, target: np.ndarray, h_now: np.ndarray, pred: np.ndarray) -> bool:
        gap = target - q
        L = float(np.hypot(gap[0], gap[1]))
        u = gap / L if L > 1e-12 else np.zeros(2)
        x = q + np.minimum(self.p.v_cap * self.taus, L)[:, None] * u
        return bool((self._clearances(x, pred) >= np.minimum(h_now, self.buffer) - 1e-9).all())

    def plan(self, q: np.ndarray, h_now: np.ndarray, pred: np.ndarray, prefer: np.ndarray) -> np.ndarray | None:
        """The haven: the end of the shortest safe candidate path, the one most along ``prefer`` among equals."""
        x = q + self.cand_s[:, :, None] * self.cand_u[:, None, :]  # (nc, nt, 2)
        ok = (self._clearances(x, pred) >= np.minimum(h_now, self.buffer) - 1e-9).all(axis=(1, 2))
        if not ok.any():
            return None
        n = float(np.hypot(prefer[0], prefer[1]))
        along = self.cand_u @ (prefer / n) if n > 1e-12 else np.zeros(len(self.cand_L))
        # the shortest first; among candidates of one length, the most along the nominal
        score = np.where(ok, self.cand_L - 1e-6 * along, np.inf)
        j = int(np.argmin(score))
        return q + self.cand_L[j] * self.cand_u[j]

    # -- one step -----------------------------------------------------------------------
    def accel(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray,
              a_nom: Callable[[], np.ndarray]) -> np.ndarray | None:
        """The acceleration that replaces the nominal's this step, None when no haven is held.

        ``p, v, a`` (no, 2): the obstacles now; ``a_nom()``: the nominal's acceleration (the
        preferred way among equally short havens; computed only when a plan is made)."""
        check = self.steps % CHECK_STEPS == 0
        self.steps += 1
        if check:
            self._check(q, p, v, a, a_nom)
        if self.haven is None and not self.returning:
            return None
        if self.haven is not None:
            gap = self.haven - q
            dist = float(np.hypot(gap[0], gap[1]))
            speed = min(self.p.v_cap, POSITION_GAIN * dist)
            v_des = gap * (speed / dist) if dist > 1e-12 else np.zeros(2)
        else:
            # back from a haven while a barrier is near: the nominal's way, at the speed the margins cover
            # (a follower held back has a large error, and its nominal would catch up at many times v_cap
            # along the barrier: the campaign's gen-0047 at 2.3 units/s with margins for 0.11)
            v_des = _clip(dq + a_nom() / ESCAPE_GAIN, self.p.v_cap)
        err = v_des - dq
        # PI: the nominal model's constant force can be wrong up to the box's edge (a point mass's unknown
        # force): the integral takes it out, within a_max (no wind-up beyond what the loop may ask for)
        self.integral = _clip(self.integral + self.p.period_s * INTEGRAL_GAIN * err, self.p.a_max)
        return _clip(ESCAPE_GAIN * err + self.integral, self.p.a_max)

    def _check(self, q: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray,
               a_nom: Callable[[], np.ndarray]) -> None:
        h_now = self._now(q, p)
        if self.returning and not (h_now < 2.0 * self.buffer).any():
            self.returning = False  # clear of every barrier: the nominal as it is
        if self.haven is None:
            # near a barrier that the follower cannot simply be pushed off: a static one, a wall, or two
            near = h_now < 2.0 * self.buffer
            if not (near[self.no:].any() or (near[:self.no] & ~self.p.moving).any() or near.sum() >= 2):
                return
            if not self._may_reach(q, p, v, a):
                return
            pred = self._predicted(p, v, a)
            if not self.threatened(q, h_now, pred) or not self.pocket(q, h_now, pred):
                return
            haven = self.plan(q, h_now, pred, a_nom())
            if haven is not None:
                if not self.returning:
                    self.integral = np.zeros(2)
                self.haven, self.threat, self.returning = haven, q.copy(), False
                self.count += 1
            return
        pred = self._predicted(p, v, a)
        assert self.threat is not None
        h_threat = self._now(self.threat, p)
        if not self.pocket(self.threat, h_threat, pred) and not self.pocket(q, h_now, pred):
            self.haven = self.threat = None  # the pocket is gone: back to the nominal (capped while near)
            self.returning = True
            return
        if not self._path_safe(q, self.haven, h_now, pred):
            haven = self.plan(q, h_now, pred, a_nom())
            if haven is not None:
                self.haven = haven
                self.count += 1

    def _may_reach(self, q: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        """Cheap pre-check: can any moving obstacle come within its buffer of q within H at all?"""
        H = self.p.horizon_s
        d = np.sqrt(((q[None] - p) ** 2).sum(axis=1)) - self.p.radii
        reach = np.sqrt((v ** 2).sum(axis=1)) * H + 0.5 * np.sqrt((a ** 2).sum(axis=1)) * H * H \
            + self.grow[-1] + self.buffer[:self.no]
        return bool(((d < reach) & self.p.moving).any())
