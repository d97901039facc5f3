"""Backup-set rows: keep an escape open before a closing pocket traps the follower.

With relative degree two, torque limits and moving obstacles the safe set of the
ECBF rows is not forward invariant: a follower between a moving obstacle and
another barrier (a wall, a static or a second moving obstacle) must leave the gap
*before* the rows of the two conflict (docs/safety.md, "Backup set").  The
backup-set CBF of Gurriet, Mote, Ames, Feron (CDC 2018) and Chen, Jankovic,
Santillo, Ames (CDC 2021) keeps the state in the set from which a *backup policy*
keeps every barrier over a horizon.  Here, in the nominal acceleration space:

* backup policy e: a constant acceleration ``a_b e`` (``a_b`` a share of the box's
  smallest torque authority, :data:`BACKUP_SHARE`), one of :data:`N_DIRS` fixed
  directions; its flow is ``q_b(tau) = q + dq tau + a_b e tau^2 / 2`` (a
  time-invariant flow, so ``d/dt h(q_b(tau_i)) = dh/dtau`` along the backup itself);
* obstacles predicted with constant acceleration, ``p + v tau + a tau^2 / 2``, the
  prediction's error covered by inflating the radius by ``j tau^3 / 6`` (j = the
  path's jerk bound over the run, agent.safety.margins.obstacle_motion);
* the backup barriers ``h_k(x, t; tau_i) = clearance of q_b(tau_i) from barrier k
  predicted at t + tau_i`` for sample times tau_i in (0, T_b];
* the direction used is the one whose backup trajectory keeps the largest
  clearance from every barrier (kept unless another is better by :data:`HYSTERESIS`);
* per barrier, its sample of smallest clearance gives one row of relative degree
  one in the torque (``d q_b / d dq = tau I``)::

      d/dt h_k = n . (dq + tau ddq - v - a tau) - j tau^2 / 2 >= -gamma h_k

  i.e. ``-tau n . ddq <= n . (dq - v - a tau) - j tau^2 / 2 + gamma h_k`` (a wall:
  ``tau u . ddq <= -u . dq + gamma h_k``), with ``ddq`` the nominal model plus the
  measured acceleration error; the torque dependence of the model error is kept
  per model of the box grid like the ECBF rows (agent.safety.obcbf.vertex_rows).

Horizon: the time to move by ``D`` (the largest moving obstacle's radius plus the
largest standoff) from rest at ``a_b``: ``T_b = sqrt(2 D / a_b)``.  What is not
proven here: the backup trajectory's end state is not required to lie in an
invariant set (after T_b the policy is not followed further), so this is the
finite-horizon version of the backup-set condition; the rows are evaluated only
when a moving obstacle and another barrier are both within the backup's reach.
Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BackupParams", "BackupSet", "BACKUP_SHARE", "N_DIRS", "N_TAU", "HYSTERESIS", "H_ACTIVE", "backup_horizon"]

#: share of the smallest torque authority of the box the backup acceleration uses (the rest
#: stays for the Coriolis / unknown-force terms and the model error)
BACKUP_SHARE = 0.5
N_DIRS = 16  # candidate directions of the backup acceleration
N_TAU = 8  # sample times in (0, T_b]
HYSTERESIS = 0.1  # a new direction must keep this much more clearance (length units)
H_ACTIVE = 2.0  # a barrier gets a backup row when its backup clearance is below this (length units)


def backup_horizon(distance: float, accel: float) -> float:
    """T_b = sqrt(2 D / a_b): the time to move D from rest at the backup acceleration."""
    return math.sqrt(2.0 * max(distance, 0.0) / max(accel, 1e-9))


@dataclass(frozen=True)
class BackupParams:
    """What the backup rows need beyond the state (built once per follower, agent.setup)."""

    accel: float  # a_b
    horizon_s: float  # T_b
    gamma: float  # the class-K gain of the rows (the ECBF's pole)
    jerk: np.ndarray  # (no,) the obstacles' jerk bounds (prediction inflation)
    ob_speed: np.ndarray  # (no,) speed bounds (the gate)
    ob_accel: np.ndarray  # (no,) acceleration bounds (the gate)
    moving: np.ndarray  # (no,) bool
    accel_margin: float  # bound on the measured acceleration error's error (per unit |c|)
    max_rows: int = 3  # barriers that get a backup row at one step (the smallest clearances)


class BackupSet:
    """Per follower (d = 2): the direction in use and the rows of one step."""

    def __init__(self, p: BackupParams, radii: np.ndarray, walls: list[tuple[float, float, float]]) -> None:
        self.p = p
        self.radii = np.asarray(radii, float)
        self.no = self.radii.size
        self.U = np.array([[w[0], w[1]] for w in walls]).reshape(-1, 2)
        self.bu = np.array([w[2] for w in walls])
        ang = 2.0 * np.pi * np.arange(N_DIRS) / N_DIRS
        self.dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (K, 2)
        self.taus = p.horizon_s * np.arange(1, N_TAU + 1) / N_TAU  # (n,)
        tt = self.taus
        # backup displacement per direction and sample: a_b e tau^2 / 2, (K, n, 2)
        self.disp = 0.5 * p.accel * self.dirs[:, None, :] * (tt * tt)[None, :, None]
        self.inflate = p.jerk[None, :] * (tt ** 3)[:, None] / 6.0  # (n, no)
        reach = 0.5 * p.accel * p.horizon_s ** 2 + H_ACTIVE
        self.reach_ob = (p.ob_speed * p.horizon_s + 0.5 * p.ob_accel * p.horizon_s ** 2 + reach
                         + self.inflate[-1] if self.no else np.zeros(0))
        self.reach_wall = reach
        self.k = -1  # the direction in use (-1: none yet)
        self.active_steps = 0  # steps with backup rows (diagnostics)

    def gate(self, h: np.ndarray, speed: float) -> bool:
        """A moving obstacle and another barrier both within the backup's reach (h: clearances)."""
        T = self.p.horizon_s
        no = self.no
        near_ob = h[:no] < self.reach_ob + speed * T
        if not np.any(near_ob & self.p.moving):
            self.k = -1
            return False
        near = int(near_ob.sum()) + int(np.count_nonzero(h[no:] < self.reach_wall + speed * T))
        if near < 2:
            self.k = -1
            return False
        return True

    def clearances(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, qb, P): backup clearances (K, n, nb), trajectories (K, n, 2), predictions (n, no, 2)."""
        tt = self.taus
        qb = q[None, None, :] + dq[None, None, :] * tt[None, :, None] + self.disp  # (K, n, 2)
        P = p[None] + v[None] * tt[:, None, None] + 0.5 * a[None] * (tt * tt)[:, None, None]  # (n, no, 2)
        e = qb[:, :, None, :] - P[None]  # (K, n, no, 2)
        h_ob = np.sqrt(np.einsum("knod,knod->kno", e, e)) - self.radii - self.inflate[None]
        h_w = self.bu[None, None, :] - qb @ self.U.T  # (K, n, nc)
        return np.concatenate([h_ob, h_w], axis=2), qb, P

    def rows(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray] | None:
        """(c, u) of the backup rows, or None: ``-tau n . ddq <= u`` written as ``c . ddq <= u``.

        ``c`` (m, 2) multiplies the follower's acceleration (its norm is the sample time tau);
        the caller substitutes the nominal model, the measured error and the margins.
        """
        h, qb, P = self.clearances(q, dq, p, v, a)
        worst = h.min(axis=(1, 2))  # (K,) the backup trajectory's smallest clearance
        best = int(np.argmax(worst))
        if self.k < 0 or worst[best] > worst[self.k] + HYSTERESIS:
            self.k = best
        hk = h[self.k]  # (n, nb)
        i_min = np.argmin(hk, axis=0)  # per barrier, the sample of smallest clearance
        h_min = hk[i_min, np.arange(hk.shape[1])]
        cand = np.nonzero(h_min < H_ACTIVE)[0]
        if cand.size == 0:
            return None
        cand = cand[np.argsort(h_min[cand], kind="stable")[: self.p.max_rows]]
        g = self.p.gamma
        c = np.zeros((cand.size, 2))
        u = np.zeros(cand.size)
        for r, b in enumerate(cand):
            i = int(i_min[b])
            tau = float(self.taus[i])
            if b < self.no:
                e = qb[self.k, i] - P[i, b]
                n = e / max(float(np.sqrt(e @ e)), 1e-12)
                c[r] = -tau * n
                u[r] = float(n @ (dq - v[b] - a[b] * tau)) - 0.5 * float(self.p.jerk[b]) * tau * tau + g * float(h_min[b])
            else:
                uw = self.U[b - self.no]
                c[r] = tau * uw
                u[r] = -float(uw @ dq) + g * float(h_min[b])
        self.active_steps += 1
        return c, u
