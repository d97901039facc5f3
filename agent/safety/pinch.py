"""Pinches: leave sideways before a moving obstacle closes the gap a follower is in.

A follower between a moving obstacle and another barrier (a wall or another
obstacle) whose surfaces approach it from opposite sides is in a pinch: the two
ECBF rows push it in opposite directions, and once the gap is narrower than the
two standoffs the rows conflict and the slack QP trades one against the other
(docs/safety.md, "Pinches"; `corral campaign` gen-0014, gen-0035: the follower
held at |tau| ~ 0.01 while the gap closed on it).  Neither row asks for the one
motion that helps, *along* the gap: both normals are nearly antiparallel and the
tangent direction is free in the QP.

Detection (every step, pure, before the QP): for each moving obstacle i and every
other barrier k with clearances h_i, h_k and unit normals n_i, n_k (pointing from
the barrier's surface to the follower) with ``n_i . n_k < -COS_OPPOSITE`` (the
follower is between them), the width ``w = h_i + h_k`` closes at the barriers'
own speed ``c = n_i . v_i + n_k . v_k`` (the follower's velocity cancels for
antiparallel normals); a pinch is when ``w - max(c, 0) T_h < so_i + so_k``, the
two standoffs the derived rows keep (agent.safety.margins.standoff), T_h the squeeze
horizon of obstacle i (agent.safety.squeeze.squeeze_horizon).

Escape, without touching any row or margin: a tangential part is added to the
nominal torque, ``Mbar a t`` with ``t`` perpendicular to ``n_i - n_k``, on the
side of ``n_i + n_k`` (for two discs or a disc and a wall this points away from the
line of closest approach, where the gap is widest); on the line itself, opposite
the barriers' tangential motion (the closing point moves with the obstacle).
``a`` steers the tangential speed to ``v_cap``, the largest speed the margins were
derived for (as the deadlock detour, agent.safety.deadlock), within ``a_max``.  The QP
still filters the result.  The side is kept while the same pair stays pinched.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["COS_OPPOSITE", "PinchEscape"]

COS_OPPOSITE = 0.5  # the normals differ by more than 120 degrees: the follower is between the two
ESCAPE_GAIN = 2.0  # 1/s: the tangential speed is reached in about half a second


class PinchEscape:
    """Per follower: find the tightest closing pinch and the tangential torque that leaves it (d = 2)."""

    def __init__(self, radii: np.ndarray, moving: np.ndarray, walls: list[tuple[float, float, float]],
                 standoffs: np.ndarray, horizon_s: np.ndarray, v_cap: float, a_max: float) -> None:
        self.radii = [float(r) for r in radii]
        self.moving = [i for i, m in enumerate(moving) if m]
        self.walls = list(walls)
        self.so = [float(x) for x in standoffs]  # obstacles, then walls (the rows' order)
        self.so_max = max(self.so) if self.so else 0.0
        self.v_other = 0.0  # the fastest obstacle's speed now (set per step by find)
        self.horizon = [float(x) for x in horizon_s]
        self.v_cap = float(v_cap)
        self.a_max = float(a_max)
        self.pair: tuple[int, int] | None = None  # the pinch being left (i, k), k >= n_obstacles: a wall
        self.sign = 1.0
        self.count = 0  # escapes started (diagnostics)

    def find(self, q: np.ndarray, p: np.ndarray, v: np.ndarray) -> tuple[int, int, float, float, float, float] | None:
        """The tightest closing pinch as (i, k, nix, niy, nkx, nky), None when there is none.

        ``p``, ``v`` (no, 2): the obstacles' centres and velocities now."""
        qx, qy = float(q[0]), float(q[1])
        no = len(self.radii)
        best = None
        pl, vl = p.tolist(), v.tolist()  # floats: this runs every step, numpy calls on 2-vectors cost more
        self.v_other = max([math.hypot(vx, vy) for vx, vy in vl]) if vl else 0.0  # (a list: no generator frames)
        for i in self.moving:
            ex, ey = qx - pl[i][0], qy - pl[i][1]
            di = math.hypot(ex, ey)
            if di < 1e-12:
                continue
            nix, niy = ex / di, ey / di
            hi = di - self.radii[i]
            vi = nix * vl[i][0] + niy * vl[i][1]  # obstacle i toward the follower
            th = self.horizon[i]
            if hi - (abs(vi) + self.v_other) * th - self.so[i] - self.so_max > 0.0:
                continue  # no barrier can close a gap this wide within the horizon
            for k in range(no + len(self.walls)):
                if k == i:
                    continue
                if k < no:
                    fx, fy = qx - pl[k][0], qy - pl[k][1]
                    dk = math.hypot(fx, fy)
                    if dk < 1e-12:
                        continue
                    nkx, nky = fx / dk, fy / dk
                    hk = dk - self.radii[k]
                    vk = nkx * vl[k][0] + nky * vl[k][1]
                else:
                    ux, uy, bu = self.walls[k - no]
                    nkx, nky = -ux, -uy
                    hk = bu - ux * qx - uy * qy
                    vk = 0.0
                if nix * nkx + niy * nky > -COS_OPPOSITE:
                    continue
                closing = vi + vk
                if closing <= 0.0:
                    continue
                slack = hi + hk - closing * th - (self.so[i] + self.so[k])
                if slack < 0.0 and (best is None or slack < best[0]):
                    best = (slack, i, k, nix, niy, nkx, nky)
        return None if best is None else best[1:]

    def accel(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """The tangential acceleration added to the nominal this step (the caller maps it through Mbar),
        None when no pinch closes."""
        found = self.find(q, p, v)
        if found is None:
            self.pair = None
            return None
        i, k, nix, niy, nkx, nky = found
        ax, ay = nix - nkx, niy - nky  # across the gap
        na = math.hypot(ax, ay)
        tx, ty = -ay / na, ax / na
        if (i, k) != self.pair:
            side = tx * (nix + nkx) + ty * (niy + nky)
            if abs(side) < 1e-3:  # on the line of closest approach: let the closing point move past
                vt = tx * float(v[i, 0]) + ty * float(v[i, 1])
                if k < len(self.radii):
                    vt += tx * float(v[k, 0]) + ty * float(v[k, 1])
                side = -vt if vt != 0.0 else 1.0
            self.sign = 1.0 if side >= 0.0 else -1.0
            self.pair = (i, k)
            self.count += 1
        tx, ty = self.sign * tx, self.sign * ty
        a = ESCAPE_GAIN * (self.v_cap - (tx * float(dq[0]) + ty * float(dq[1])))
        a = min(max(a, -self.a_max), self.a_max)
        return np.array([a * tx, a * ty])
