"""Backup-set rows (agent/safety/backup.py, opt-in): the rows are the CBF condition of the backup clearances."""

from __future__ import annotations

import numpy as np
import pytest

from agent.safety.backup import BackupParams, BackupSet


def _set() -> BackupSet:
    p = BackupParams(accel=2.0, horizon_s=1.0, gamma=1.0, jerk=np.zeros(2), ob_speed=np.array([0.3, 0.0]),
                     ob_accel=np.zeros(2), moving=np.array([True, False]), accel_margin=0.0)
    return BackupSet(p, np.array([1.0, 1.0]), [(0.0, 1.0, 3.0)])  # two discs and y <= 3


def test_backup_clearances_are_those_of_the_constant_acceleration_flow() -> None:
    b = _set()
    q, dq = np.array([0.0, 1.0]), np.array([0.5, 0.0])
    p, v, a = np.array([[2.0, 1.0], [-2.0, 1.0]]), np.array([[-0.3, 0.0], [0.0, 0.0]]), np.zeros((2, 2))
    h, _, _ = b.clearances(q, dq, p, v, a)
    k, i = 5, 3
    tau = b.taus[i]
    e = b.dirs[k]
    qb = q + dq * tau + 0.5 * 2.0 * e * tau ** 2
    assert h[k, i, 0] == pytest.approx(np.linalg.norm(qb - (p[0] + v[0] * tau)) - 1.0)
    assert h[k, i, 1] == pytest.approx(np.linalg.norm(qb - p[1]) - 1.0)
    assert h[k, i, 2] == pytest.approx(3.0 - qb[1])


def test_a_backup_row_is_the_cbf_condition_of_its_clearance() -> None:
    """Static disc: d/dt h(q_b(tau)) along (q, dq) moving with ddq is n.(dq + tau ddq) (finite differences);
    the row c . ddq <= u holds exactly when that derivative is >= -gamma h."""
    b = _set()
    q, dq = np.array([0.0, 1.0]), np.array([0.8, 0.1])
    p, v, a = np.array([[3.0, 1.2], [-2.0, -3.0]]), np.zeros((2, 2)), np.zeros((2, 2))
    rows = b.rows(q, dq, p, v, a)
    assert rows is not None
    c, u = rows
    h, _, _ = b.clearances(q, dq, p, v, a)
    hk = h[b.k]
    bar = int(np.argmin(hk.min(axis=0)))
    i = int(np.argmin(hk[:, bar]))
    rng = np.random.default_rng(1)
    for _ in range(20):
        ddq = rng.normal(size=2) * 3.0
        eps = 1e-6
        q1, dq1 = q + dq * eps + 0.5 * ddq * eps ** 2, dq + ddq * eps
        h1, _, _ = b.clearances(q1, dq1, p, v, a)
        rate = (h1[b.k, i, bar] - hk[i, bar]) / eps
        row = 0  # the smallest clearance comes first
        assert (c[row] @ ddq <= u[row]) == (rate >= -1.0 * hk[i, bar] - 1e-4) or abs(rate + hk[i, bar]) < 1e-3
