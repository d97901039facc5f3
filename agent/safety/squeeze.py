"""Squeezes: a moving obstacle's barrier on the set it sweeps over a short horizon.

With relative degree two, torque limits and a moving obstacle, the safe set is not
forward invariant: an obstacle that closes a gap against a half-plane (or another
obstacle) traps a follower that only reacts to the obstacle's *current* disc -- the
ECBF pushes it straight away from the obstacle, into the wall, and the two rows
conflict when the gap closes (docs/safety.md, "Squeezes").

The predictive check used here: for each moving obstacle k and half-plane j, the
gap between them is predicted over a horizon ``T_h``: an obstacle moving toward the
wall closes it at up to its speed bound over the run.  When the predicted gap falls below the width the two inflated sets need
(the two standoffs: the passage closes within T_h), obstacle k's row is written for
a *strip*: the segment from its centre to the wall, widened to the half-chord that
the predicted disc cuts ``needed`` below the wall -- the part of the passage that
will close -- whenever the follower's clearance to that strip is smaller than to the
disc.  A follower caught between the
obstacle and the wall then sees a clearance measured *along* the wall and leaves
sideways while the gap is still open -- with the same ECBF, the same margins and the
same QP.  The stadium contains the disc, so its row implies the obstacle's own.  For
an interior closest point the segment's own growth is normal to the row's normal:
the effective velocity takes the follower's along-segment velocity, so the curvature
term has no along-segment part (a cylinder, not a sphere).  A prediction, not a
proof: the obstacle's direction is held over T_h (docs/safety.md, "Squeezes").

Horizon (agent.safety.squeeze.squeeze_horizon): the time to move sideways by the
obstacle's radius plus its standoff from rest, accelerating and braking at a tenth
of the smallest torque authority of the box: ``T_h = 2 sqrt(10 D / a_auth)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ESCAPE_SHARE", "squeeze_horizon", "stadium_points", "squeeze_times"]

#: share of the worst-case torque authority a sideways escape may use (the rest stays for the rows)
ESCAPE_SHARE = 0.1


def squeeze_horizon(radius: float, standoff: float, accel_authority: float) -> float:
    """T_h = 2 sqrt(D / (ESCAPE_SHARE a_auth)), D = radius + standoff (bang-bang over D)."""
    a = max(ESCAPE_SHARE * accel_authority, 1e-9)
    return 2.0 * math.sqrt(max(radius + standoff, 0.0) / a)


def _targets(p: np.ndarray, radii: np.ndarray, i: int, walls: list[tuple[float, float, float]],
             obstacle_targets: bool) -> list[tuple[int, float, float, float]]:
    """What obstacle i can squeeze a follower against: (k, ux, uy, b_u) with u.q <= b_u the barrier's
    side facing i -- a half-plane itself (k = its index in ``walls``), or another obstacle's tangent
    plane at its point nearest to i (k = nc + j)."""
    out = [(j, ux, uy, bu) for j, (ux, uy, bu) in enumerate(walls)]
    if obstacle_targets:
        nc = len(walls)
        px, py = float(p[i, 0]), float(p[i, 1])
        for j in range(p.shape[0]):
            if j == i:
                continue
            dx, dy = float(p[j, 0]) - px, float(p[j, 1]) - py
            d = math.hypot(dx, dy)
            if d > 1e-12:
                ux, uy = dx / d, dy / d
                out.append((nc + j, ux, uy, ux * float(p[j, 0]) + uy * float(p[j, 1]) - float(radii[j])))
    return out


def stadium_points(q: np.ndarray, dq: np.ndarray, p: np.ndarray, v: np.ndarray, radii: np.ndarray,
                   horizon: np.ndarray, moving: np.ndarray, walls: list[tuple[float, float, float]],
                   needed: np.ndarray, speed_bound: np.ndarray, needed_ob: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_eff, v_eff, active): each squeezing obstacle's closest stadium point (d = 2).

    ``walls`` are the half-planes as unit normal and offset (ux, uy, b_u): a.q <= b;
    ``needed[i, j]`` the width the inflated sets need between obstacle i and wall j, and
    ``needed_ob[i, j]`` (optional) between obstacles i and j: with it, obstacle i also
    squeezes against every other obstacle j, taken as the tangent plane of j's disc
    facing i (the strip to that plane covers the part of the lens that closes).
    Obstacle i squeezes against barrier k when the two approach each other and their gap,
    predicted over ``horizon[i]`` at the speed bounds ``speed_bound`` (both obstacles'
    for a pair), falls below the width needed; its row is then written for the stadium
    from its centre to that barrier.  ``active`` tells which were replaced.
    """
    p_eff, v_eff = p.copy(), v.copy()
    active = np.zeros(p.shape[0], dtype=bool)
    qx, qy = float(q[0]), float(q[1])
    nc = len(walls)
    for i in np.nonzero(moving)[0]:
        px, py = float(p[i, 0]), float(p[i, 1])
        vx, vy = float(v[i, 0]), float(v[i, 1])
        r, th = float(radii[i]), float(horizon[i])
        best = None
        disc = math.inf
        for k, ux, uy, bu in _targets(p, radii, i, walls, needed_ob is not None):
            dist_now = bu - ux * px - uy * py  # centre to the barrier's facing side
            if k < nc:
                rel, bound, need = ux * vx + uy * vy, float(speed_bound[i]), float(needed[i, k])
            else:
                j = k - nc
                rel = ux * (vx - float(v[j, 0])) + uy * (vy - float(v[j, 1]))
                bound, need = float(speed_bound[i]) + float(speed_bound[j]), float(needed_ob[i, j])  # type: ignore[index]
            # approaching: the gap may close at up to the speed bound over the horizon
            closing = bound if rel > 0.0 else 0.0
            dist_pred = dist_now - th * closing
            if dist_pred - r >= need or dist_now <= 0.0:
                continue
            if disc == math.inf:
                disc = math.hypot(qx - px, qy - py) - r
            # the part of the strip the predicted disc closes: half-chord at `need` short of the barrier
            half = math.sqrt(max(r * r - max(dist_pred - need, 0.0) ** 2, 0.0))
            # the strip from the centre to the barrier, half-width `half`: clearance across it.  Against
            # another obstacle the strip has a flat end past the tangent plane (no round cap there: the
            # cap would cover the other disc's surface, where a follower leaving the lens slides along)
            end = dist_now if k < nc else math.inf
            s = min(max((qx - px) * ux + (qy - py) * uy, 0.0), end)
            cx, cy = px + s * ux, py + s * uy
            clear = math.hypot(qx - cx, qy - cy) - half
            if clear < disc and (best is None or clear < best[0]):
                best = (clear, cx, cy, s, end, ux, uy)
        if best is None:
            continue
        clear, cx, cy, s, L, ux, uy = best
        # one row per obstacle with radius r: put the row's centre r - half beyond the strip's closest
        # point (away from q), so that |q - p_eff| - r is the strip's clearance
        dx, dy = cx - qx, cy - qy
        n = math.hypot(dx, dy)
        shift = r - (n - clear)  # = r - half
        if n > 1e-12:
            cx, cy = cx + shift * dx / n, cy + shift * dy / n
        p_eff[i, 0], p_eff[i, 1] = cx, cy
        if 0.0 < s < L:
            along = (float(dq[0]) - vx) * ux + (float(dq[1]) - vy) * uy
            v_eff[i, 0], v_eff[i, 1] = vx + along * ux, vy + along * uy
        active[i] = True
    return p_eff, v_eff, active


def squeeze_times(paths: np.ndarray, radii: np.ndarray, walls: list[tuple[float, float, float]], horizon: np.ndarray,
                  moving: np.ndarray, speed_bound: np.ndarray, needed: np.ndarray, needed_ob: np.ndarray | None,
                  step_s: float) -> np.ndarray:
    """Per time of the grid ``paths`` is sampled on (step ``step_s``): can any strip be active then?

    The necessary condition of :func:`stadium_points` without the direction test, with
    each gap padded by what it can close between two grid points: a tick whose two
    neighbouring grid points are both False skips the strip search (the obstacles are the
    same for every follower, so this is computed once, from the scenario's paths).
    ``paths`` (no, n, 2).
    """
    no, n = paths.shape[0], paths.shape[1]
    out = np.zeros(n, dtype=bool)
    for i in np.nonzero(moving)[0]:
        pi = paths[i]
        for j, (ux, uy, bu) in enumerate(walls):
            dist = bu - pi[:, 0] * ux - pi[:, 1] * uy
            close = float(speed_bound[i]) * (float(horizon[i]) + step_s)
            # stadium_points skips an obstacle whose centre is beyond the wall (dist <= 0 at the tick)
            out |= (dist - radii[i] - close < needed[i, j]) & (dist > -step_s * float(speed_bound[i]))
        if needed_ob is None:
            continue
        for j in range(no):
            if j == i:
                continue
            dist = np.linalg.norm(paths[j] - pi, axis=1) - radii[j]
            close = (float(speed_bound[i]) + float(speed_bound[j])) * (float(horizon[i]) + step_s)
            out |= dist - radii[i] - close < needed_ob[i, j]
    return out
