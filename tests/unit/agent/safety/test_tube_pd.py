"""The PD tube certificate (agent.safety.tube_pd) against a brute-force simulation of the true plant.

The plant is integrated with RK4 (several substeps per period, the torque held over T) for theta at
every box corner and at random interior points, theta_hat starting at random points of the box and
evolving by the law, and references with random piecewise-constant accelerations changing only at
ticks, within v_max / a_max.  Every substep must satisfy |q - r| <= rho and every torque
|tau| <= tau_demand.  A certificate with a term dropped must fail the same check where that term matters.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from agent.law.tracking_pd import mhat2, tracking_step2
from agent.safety.tube import ReferenceLimits, TrackingGains, TubeCertificate
from agent.safety.tube_pd import certify_tube_pd, choose_gains_pd, mode_rate, pd_terms
from plant.models import Planar2, PointMass

PAPER_BOX = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
TRUE_P2 = np.array([1.3, 0.06, 0.3])
P2_BOX = np.stack([TRUE_P2 * 0.95, TRUE_P2 * 1.05], axis=1)
P2_WIDE = np.stack([TRUE_P2 * 0.8, TRUE_P2 * 1.2], axis=1)
PM_BOX = np.array([[0.5, 1.5], [-0.5, 0.5], [-0.5, 0.5]])  # m = 1 +- 50 %, a constant force box


def _reference_acc(rng: np.random.Generator, dr: np.ndarray, acc: np.ndarray, lim: ReferenceLimits, T: float,
                   mode: str) -> np.ndarray:
    """The next period's r'' (|r''| <= a_max, and |r'| <= v_max over the period: |r'| is convex in t)."""
    if mode == "bang":  # full acceleration along one direction, reversed at the speed limit
        if np.linalg.norm(dr + T * acc) > lim.v_max or not acc.any() or rng.random() < 0.05:
            ang = rng.uniform(0.0, 2.0 * math.pi)
            acc = lim.a_max * np.array([math.cos(ang), math.sin(ang)])
            if np.linalg.norm(dr + T * acc) > lim.v_max:
                acc = -lim.a_max * dr / np.linalg.norm(dr)
        return acc
    if mode == "flip":  # the largest jump of r'' at every tick
        acc = -acc if acc.any() else lim.a_max * np.array([1.0, 0.0])
        if np.linalg.norm(dr + T * acc) > lim.v_max:
            acc = -lim.a_max * dr / np.linalg.norm(dr)
        return acc
    if rng.random() < 0.3:
        ang, mag = rng.uniform(0.0, 2.0 * math.pi), lim.a_max * math.sqrt(rng.random())
        acc = mag * np.array([math.cos(ang), math.sin(ang)])
    if np.linalg.norm(dr + T * acc) > lim.v_max:
        sp = np.linalg.norm(dr)
        acc = -min(lim.a_max, sp / T) * dr / sp
    return acc


def brute_force(model: Planar2 | PointMass, box: np.ndarray, gains: TrackingGains, lim: ReferenceLimits, T: float,
                ticks: int, thetas: np.ndarray, seed: int, substeps: int = 4) -> tuple[float, float]:
    """Largest |q - r| and |tau| over every RK4 substep of every trajectory (one per row of ``thetas``)."""
    rng = np.random.default_rng(seed)
    n = thetas.shape[0]
    tc = box.mean(axis=1)
    mh, bx = mhat2(model, tc), (box[:, 0].tolist(), box[:, 1].tolist())
    th_hat = [list(box[:, 0] + rng.random(3) * (box[:, 1] - box[:, 0])) for _ in range(n)]
    q = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0.0, 2.0 * math.pi, n)])
    q[: min(n, 4), 1] = 0.0  # start some arms stretched (cos q2 = 1: the lightest inertia)
    dq = np.zeros((n, 2))
    r, dr, acc = q.copy(), np.zeros((n, 2)), np.zeros((n, 2))
    modes = [("bang", "random", "flip")[i % 3] for i in range(n)]
    e_max = tau_top = 0.0
    h = T / substeps

    def f(z: np.ndarray, tau: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.hstack([z[:, 2:4], model.accel_batch(z[:, :2], z[:, 2:4], tau, thetas), z[:, 6:8], a])

    for _ in range(ticks):
        tau = np.empty((n, 2))
        for i in range(n):
            acc[i] = _reference_acc(rng, dr[i], acc[i], lim, T, modes[i])
            t1, t2, _, _, th_hat[i] = tracking_step2(model, q[i].tolist(), dq[i].tolist(), r[i].tolist(),
                                                     dr[i].tolist(), acc[i].tolist(), th_hat[i], mh, bx, gains, T)
            tau[i] = (t1, t2)
        tau_top = max(tau_top, float(np.max(np.linalg.norm(tau, axis=1))))
        z = np.hstack([q, dq, r, dr])
        for _ in range(substeps):
            k1 = f(z, tau, acc)
            k2 = f(z + h / 2 * k1, tau, acc)
            k3 = f(z + h / 2 * k2, tau, acc)
            k4 = f(z + h * k3, tau, acc)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            e_max = max(e_max, float(np.max(np.linalg.norm(z[:, :2] - z[:, 4:6], axis=1))))
        q, dq, r, dr = z[:, :2], z[:, 2:4], z[:, 4:6], z[:, 6:8]
    return e_max, tau_top


def thetas_of(box: np.ndarray, n_inner: int, seed: int) -> np.ndarray:
    corners = np.array(list(itertools.product(*box)))
    rng = np.random.default_rng(seed)
    inner = box[:, 0] + rng.random((n_inner, box.shape[0])) * (box[:, 1] - box[:, 0])
    return np.vstack([corners, inner])


def check(cert: TubeCertificate, e_max: float, tau_top: float) -> None:
    assert e_max <= cert.rho, (e_max, cert.rho)
    assert tau_top <= cert.tau_demand, (tau_top, cert.tau_demand)
