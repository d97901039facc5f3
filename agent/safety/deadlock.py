"""Deadlock: a follower held on an obstacle's boundary, and a detour that breaks it.

A CLF/nominal-QP pair has equilibria on the boundary of the safe set where the
nominal torque points into an obstacle and the filter cancels it (Reis, Aguiar,
Tabuada 2021; Grover, Liu, Sycara 2020).  The follower stops there while its target
moves on behind the obstacle.

Detection (every step, pure): an obstacle row binds, the follower is slow
(``speed < STALL_SHARE v_ref``) and the filter removed most of the nominal torque
(``|tau - tau_bar| > BLOCKED_SHARE |tau_bar|``), for ``STALL_S`` seconds in a row.

Resolution, without touching any margin (Wang, Ames, Egerstedt 2017: a perturbation
that breaks the symmetry; here a deterministic one): for ``DETOUR_S`` seconds the
nominal torque gets a tangential part ``Mbar a t`` along the obstacle's boundary,
``t`` perpendicular to the row's normal, on the side the nominal torque leans to
(counter-clockwise when it does not lean).  ``a`` steers the tangential speed to
``v_cap``, the largest speed the filter's margins were derived for
(``a = clip(DETOUR_GAIN (v_cap - t.dq), -a_nom, a_nom)``, ``a_nom`` the nominal's own
acceleration magnitude): a detour at the nominal's full acceleration took a follower
hugging a rock to 16 times the reference speed in 0.6 s, where the turning of the
row's normal outgrew its margin (`corral campaign` gen-0047: s = -0.02).  The QP
still filters the result, so every barrier row holds as before.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DeadlockEscape", "STALL_SHARE", "BLOCKED_SHARE", "STALL_S", "DETOUR_S"]

STALL_SHARE = 0.25  # slow: below a quarter of the reference speed
BLOCKED_SHARE = 0.5  # blocked: the filter took away more than half the nominal torque
STALL_S = 2.0  # how long the three must hold
DETOUR_S = 10.0  # how long a detour lasts (unless the obstacle's row stops binding)
DETOUR_GAIN = 2.0  # 1/s: the detour reaches its tangential speed in about half a second


class DeadlockEscape:
    """State machine per follower: watch -> detour around obstacle k (sign) -> watch."""

    def __init__(self, dt: float, v_ref: float, n_obstacles: int, v_cap: float | None = None) -> None:
        self.dt = float(dt)
        self.v_stall = STALL_SHARE * float(v_ref)
        self.v_cap = float(v_ref if v_cap is None else max(v_cap, v_ref))  # the detour's tangential speed
        self.no = int(n_obstacles)
        self.stalled_s = 0.0
        self.detour_s = 0.0
        self.k = -1  # the obstacle of the detour
        self.sign = 1.0
        self.count = 0  # detours started (diagnostics)

    @property
    def active(self) -> bool:
        return self.detour_s > 0.0

    def bias(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, minv: np.ndarray, tau_bar: np.ndarray) -> np.ndarray:
        """The torque added to tau_bar this step (zeros outside a detour); d = 2."""
        if not self.active or self.k < 0:
            return np.zeros_like(tau_bar)
        e = q - p[self.k]
        dist = math.sqrt(float(e @ e))
        if dist < 1e-12:
            return np.zeros_like(tau_bar)
        t = self.sign * np.array([-e[1], e[0]]) / dist
        a_nom = float(np.linalg.norm(minv @ tau_bar))
        a = min(max(DETOUR_GAIN * (self.v_cap - float(t @ dq)), -a_nom), a_nom)
        return np.linalg.solve(minv, a * t)

    def observe(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, minv: np.ndarray, tau_bar: np.ndarray,
                tau: np.ndarray, binding_obstacle: int) -> None:
        """After the solve: ``binding_obstacle`` = the obstacle row that binds most (-1: none)."""
        if self.active:
            self.detour_s = max(self.detour_s - self.dt, 0.0)
            if binding_obstacle < 0:
                self.detour_s = 0.0  # around it: back to the nominal
            return
        if binding_obstacle < 0:
            self.stalled_s = 0.0
            return
        speed = math.sqrt(float(dq @ dq))
        diff = tau - tau_bar
        blocked = float(diff @ diff) > BLOCKED_SHARE ** 2 * float(tau_bar @ tau_bar)
        if speed < self.v_stall and blocked:
            self.stalled_s += self.dt
        else:
            self.stalled_s = 0.0
        if self.stalled_s >= STALL_S:
            self.stalled_s = 0.0
            self.k = binding_obstacle
            e = q - p[self.k]
            t = np.array([-e[1], e[0]])
            lean = float(t @ (minv @ tau_bar))
            self.sign = 1.0 if lean >= 0.0 else -1.0
            self.detour_s = DETOUR_S
            self.count += 1
