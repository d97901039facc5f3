"""The plan's goals ``g_k``: the target's projection onto the inflated free set, and a way around discs.

The free set at time ``t`` inflated by the margin ``m`` is
``F_m(t) = {x : a_j . x <= b_j - m, |x - p_k(t)| >= R_k + m}`` (nonconvex).  Its nearest point
to ``x`` is one of finitely many candidates: ``x`` itself, the radial projections onto each
circle, the projections onto each line, and the line-line, circle-line and circle-circle
corners; :func:`project` keeps the feasible candidates and returns the nearest one (a small
``eps`` beyond the inflated boundary, so the goal is strictly free).

A follower whose straight segment to its goal crosses an inflated disc would slide along the
tangent rows of the plan QP and stall behind the disc.  :class:`GoalPlanner` then routes the goal
sequence along the shortest path of a visibility graph over circumscribed polygons of the
discs in range (recomputed only while the line is blocked, at most every ``refresh_s``): the
knot goals advance along that polyline at ``v_max`` and end at the projected target.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.csgraph import dijkstra

from .environment import Environment

__all__ = ["project", "GoalPlanner"]


def _feasible(pts: np.ndarray, cen: np.ndarray, rad: np.ndarray, con_a: np.ndarray, con_b: np.ndarray) -> np.ndarray:
    """Mask of points (n, 2) outside every disc (cen (nn, 2), rad (nn,)) and inside every half-plane."""
    ok = np.ones(pts.shape[0], dtype=bool)
    if cen.shape[0]:
        d2 = ((pts[:, None, :] - cen[None, :, :]) ** 2).sum(axis=2)
        ok &= np.all(d2 >= (rad * rad)[None, :], axis=1)
    if con_a.shape[0]:
        ok &= np.all(pts @ con_a.T <= con_b[None, :], axis=1)
    return ok


def _project_all(x: np.ndarray, cen: np.ndarray, rad: np.ndarray, con_a: np.ndarray, con_b: np.ndarray,
                 eps: float) -> np.ndarray:
    """:func:`project` with every disc's corners (no pruning)."""
    return project(x, cen, rad, con_a, con_b, eps, prune=False)


def project(x: np.ndarray, cen: np.ndarray, rad: np.ndarray, con_a: np.ndarray, con_b: np.ndarray,
            eps: float = 1e-3, prune: bool = True) -> np.ndarray:
    """Nearest point to ``x`` of ``{|y - cen_k| >= rad_k, con_a . y <= con_b}`` (module docstring).

    The candidates are placed ``eps`` inside the free set.  When none is feasible (an empty free
    set nearby), ``x`` is returned unchanged.
    """
    x = np.asarray(x, dtype=float)
    if _feasible(x[None, :], cen, rad, con_a, con_b)[0]:
        return x.copy()
    # only the discs near x can hold the nearest free point's corners (the others are feasible
    # for every candidate within their clearance: the nearest candidate is never farther than
    # the nearest disc's radial projection)
    if cen.shape[0] and prune:
        gap = np.sqrt(((cen - x[None, :]) ** 2).sum(axis=1)) - rad
        inside = gap < 0.0
        bound = float(np.max(np.where(inside, -gap, 0.0))) + eps if inside.any() else 0.0
        if con_a.shape[0]:
            bound = max(bound, float(np.max(con_a @ x - con_b)) + eps)
        keep = gap <= 2.0 * bound + eps
        all_cen, all_rad = cen, rad
        cen, rad = cen[keep], rad[keep]
    else:
        all_cen, all_rad = cen, rad
    r = rad + eps
    b = con_b - eps
    cands = [x[None, :]]
    if cen.shape[0]:
        diff = x[None, :] - cen
        dist = np.sqrt((diff * diff).sum(axis=1))
        u = np.where(dist[:, None] > 1e-12, diff / np.maximum(dist, 1e-12)[:, None], np.array([1.0, 0.0]))
        cands.append(cen + r[:, None] * u)
    if con_a.shape[0]:
        cands.append(x[None, :] - np.maximum(con_a @ x - b, 0.0)[:, None] * con_a)
        for i in range(con_a.shape[0]):
            for j in range(i + 1, con_a.shape[0]):
                M = np.stack([con_a[i], con_a[j]])
                if abs(np.linalg.det(M)) > 1e-12:
                    cands.append(np.linalg.solve(M, np.array([b[i], b[j]]))[None, :])
            if cen.shape[0]:
                # circle-line corners: the foot of the centre on the line, +- the half chord
                s = cen @ con_a[i] - b[i]
                foot = cen - s[:, None] * con_a[i][None, :]
                half = np.sqrt(np.maximum(r * r - s * s, 0.0))
                tang = np.array([-con_a[i][1], con_a[i][0]])
                ok = np.abs(s) <= r
                cands.append((foot + half[:, None] * tang)[ok])
                cands.append((foot - half[:, None] * tang)[ok])
    n = cen.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            d = cen[j] - cen[i]
            dd = math.hypot(d[0], d[1])
            if dd < 1e-12 or dd > r[i] + r[j] or dd < abs(r[i] - r[j]):
                continue
            a = (r[i] ** 2 - r[j] ** 2 + dd * dd) / (2.0 * dd)
            hh = math.sqrt(max(r[i] ** 2 - a * a, 0.0))
            base = cen[i] + a * d / dd
            perp = np.array([-d[1], d[0]]) / dd
            cands.append(np.stack([base + hh * perp, base - hh * perp]))
    pts = np.concatenate(cands)
    ok = _feasible(pts, all_cen, all_rad + 0.5 * eps, con_a, con_b - 0.5 * eps)
    if not ok.any():
        if all_cen.shape[0] != cen.shape[0]:
            # the pruned discs' corners were needed after all: the full candidate set
            return _project_all(x, all_cen, all_rad, con_a, con_b, eps)
        return x.copy()
    pts = pts[ok]
    k = int(np.argmin(((pts - x[None, :]) ** 2).sum(axis=1)))
    return pts[k].copy()


def _seg_clear(p: np.ndarray, q: np.ndarray, cen: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """For segments p[i] -> q[i] (n, 2): True where no disc (cen, rad) comes closer than its radius."""
    if cen.shape[0] == 0:
        return np.ones(p.shape[0], dtype=bool)
    d = q - p
    L2 = np.maximum((d * d).sum(axis=1), 1e-18)
    w = cen[None, :, :] - p[:, None, :]  # (n, nn, 2)
    s = np.clip((w * d[:, None, :]).sum(axis=2) / L2[:, None], 0.0, 1.0)
    close = p[:, None, :] + s[:, :, None] * d[:, None, :] - cen[None, :, :]
    return np.all((close * close).sum(axis=2) >= (rad * rad)[None, :], axis=1)


def _visible_radius(r0: np.ndarray, goal: np.ndarray, cen: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """The discs' radii for visibility: a hair inside the inflated radius, and inside the start's
    and the goal's own distances (a point on the margin must still see out of its disc)."""
    d0 = np.linalg.norm(cen - r0[None, :], axis=1)
    dg = np.linalg.norm(cen - goal[None, :], axis=1)
    # 0.97: a segment that leaves a point of the circle toward a polygon vertex dips below the
    # point's own distance; the plan QP, not the route, keeps the clearance
    return np.minimum(rad * 0.999, np.minimum(d0, dg) * 0.97)


class GoalPlanner:
    """Goal sequences for the plan QP (module docstring).

    Parameters
    ----------
    env : Environment
        Discs and half-planes.
    margin : float
        Inflation of every barrier (the plan's margin).
    v_max : float
        The reference's speed bound (the goals advance along a detour at this speed).
    h : float
        Knot spacing.
    horizon : int
        Number of knots N.
    extra : float
        Goals keep this much beyond the inflated boundary (room for the plan's own padding).
    sides : int
        Vertices of the polygon circumscribed about each inflated disc.
    refresh_s : float
        A detour is recomputed at most this often while the line stays blocked.
    """

    def __init__(self, env: Environment, margin: float, v_max: float, h: float, horizon: int,
                 extra: float = 0.1, sides: int = 12, refresh_s: float = 1.0) -> None:
        self.env = env
        self.margin = float(margin)
        self.v_max = float(v_max)
        self.h = float(h)
        self.horizon = int(horizon)
        self.extra = float(extra)
        self.sides = int(sides)
        self.refresh_s = float(refresh_s)
        self._waypoints: np.ndarray = np.zeros((0, 2))
        self._made_at = -math.inf
        #: how many detours were computed (visibility graph + shortest path)
        self.detours = 0
        #: the last call's route: r0, the detour's waypoints, the projected target at the horizon
        self.poly: np.ndarray = np.zeros((0, 2))

    def along(self, distance: float) -> np.ndarray:
        """The point at arc length ``distance`` along the last route (its end beyond it)."""
        poly = self.poly
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = min(max(float(distance), 0.0), float(cum[-1]))
        return np.array([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])])

    def _inflated(self, idx: int) -> tuple[np.ndarray, np.ndarray]:
        env = self.env
        cen = env.positions_at(np.array([idx]))[0]
        return cen, env.radii + self.margin + self.extra

    def _detour(self, r0: np.ndarray, goal: np.ndarray, cen: np.ndarray, rad: np.ndarray) -> np.ndarray:
        """Waypoints of the shortest visibility-graph path r0 -> goal (goal excluded)."""
        K = self.sides
        ang = 2.0 * math.pi * (np.arange(K) + 0.5) / K
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        # circumscribed polygon (a hair larger): its edges stay outside the inflated disc
        R_out = rad / math.cos(math.pi / K) * 1.001 + 1e-3
        reach = np.linalg.norm(goal - r0) + 2.0 * float(rad.max(initial=0.0))
        dist = np.linalg.norm(cen - r0[None, :], axis=1) - rad
        use = np.flatnonzero(dist <= reach)
        verts = (cen[use, None, :] + R_out[use, None, None] * ring[None, :, :]).reshape(-1, 2)
        env = self.env
        ok = _feasible(verts, cen, rad, env.con_a, env.con_b - self.margin - self.extra)
        nodes = np.vstack([r0[None, :], goal[None, :], verts[ok]])
        n = nodes.shape[0]
        ii, jj = np.triu_indices(n, 1)
        # a reference resting at the plan's margin lies inside the goal's (wider) inflation: shrink each
        # disc to the start's and the goal's distance, else no segment leaves the start and no route exists
        vis = _seg_clear(nodes[ii], nodes[jj], cen, _visible_radius(r0, goal, cen, rad))
        w = np.linalg.norm(nodes[ii] - nodes[jj], axis=1)
        graph = np.zeros((n, n))
        graph[ii[vis], jj[vis]] = w[vis]
        graph = graph + graph.T
        dist_g, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
        if not math.isfinite(float(dist_g[1])):
            return np.zeros((0, 2))
        path = []
        k = int(pred[1])
        while k > 0:
            path.append(nodes[k])
            k = int(pred[k])
        return np.array(path[::-1]).reshape(-1, 2)

    def goals(self, r0: np.ndarray, t0: float, target: np.ndarray, target_velocity: np.ndarray) -> np.ndarray:
        """Goals (N, 2) of the knots ``t0 + k h``, k = 1..N.

        Parameters
        ----------
        r0 : ndarray (2,)
            The reference's position at ``t0``.
        t0 : float
            The plan's start (a control tick).
        target, target_velocity : ndarray (2,)
            The follower's target and its velocity at ``t0`` (extrapolated linearly over the horizon).
        """
        env, N, h = self.env, self.horizon, self.h
        r0 = np.asarray(r0, dtype=float)
        i0 = env.index_of(t0)
        step = int(round(h / env.dt_table))
        con_b = env.con_b - self.margin - self.extra
        # the projected target at the horizon's end and at its first knot (goals in between interpolate)
        out_end = []
        for k in (1, N):
            cen_k, rad_k = self._inflated(i0 + k * step)
            x = np.asarray(target, dtype=float) + np.asarray(target_velocity, dtype=float) * k * h
            out_end.append(project(x, cen_k, rad_k, env.con_a, con_b))
        g1, gN = out_end
        lam = (np.arange(1, N + 1) - 1.0) / max(N - 1, 1)
        targets = g1[None, :] + lam[:, None] * (gN - g1)[None, :]
        cen, rad = self._inflated(i0)
        if _seg_clear(r0[None, :], gN[None, :], cen, rad)[0]:
            self._waypoints = np.zeros((0, 2))
            self.poly = np.stack([r0, gN])
            return targets
        if self._waypoints.shape[0] == 0 or t0 - self._made_at >= self.refresh_s:
            self._waypoints = self._detour(r0, gN, cen, rad)
            self._made_at = t0
            self.detours += 1
        wp = self._waypoints
        # skip the waypoints already passed: start from the last one visible from r0
        if wp.shape[0]:
            vis = _seg_clear(np.repeat(r0[None, :], wp.shape[0], axis=0), wp, cen, _visible_radius(r0, gN, cen, rad))
            first = int(np.flatnonzero(vis)[-1]) if vis.any() else 0
            wp = wp[first:]
        poly = np.vstack([r0[None, :], wp, gN[None, :]])
        self.poly = poly
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.minimum(np.arange(1, N + 1) * h * self.v_max, cum[-1])
        gx = np.interp(s, cum, poly[:, 0])
        gy = np.interp(s, cum, poly[:, 1])
        out = np.stack([gx, gy], axis=1)
        done = s >= cum[-1]
        out[done] = targets[done]
        return out
