"""Fixed-step simulation of the delayed error system (22) with a history buffer.

Explicit Euler on a uniform grid; a delayed value x(t - T) is read from the
stored trajectory by linear interpolation (the initial function is constant,
x(s) = x(0) for s <= 0).  Used as an independent cross-check of the LMI
certificate (tests, docs) and for the leaders' acceleration residual.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

__all__ = ["SimResult", "delay_grid", "simulate_error_system", "simulate_delayed"]


@dataclass(frozen=True)
class SimResult:
    """Trajectory norms of a simulation.

    Attributes
    ----------
    t : ndarray
        Sample times.
    e_norm, v_norm : ndarray
        Euclidean norms of e(t) and v(t) (all followers and axes).
    """

    t: np.ndarray
    e_norm: np.ndarray
    v_norm: np.ndarray

    def growth(self, window: float = 0.2) -> float:
        """max |E| over the last ``window`` fraction of the run over max |E| over the first one."""
        tot = np.hypot(self.e_norm, self.v_norm)
        n = max(1, int(window * tot.size))
        return float(tot[-n:].max() / max(tot[:n].max(), 1e-300))

    def tail(self, window: float = 0.2) -> float:
        """max |e| over the last ``window`` fraction of the run."""
        n = max(1, int(window * self.e_norm.size))
        return float(self.e_norm[-n:].max())


def delay_grid(delay_fns: Sequence[Callable[[float], float]], t_end: float, dt: float) -> np.ndarray:
    """Delays T_a(t_i) on the grid t_i = i dt, shape (n_steps + 1, X)."""
    n = int(round(t_end / dt))
    ts = np.arange(n + 1) * dt
    return np.array([[float(f(t)) for f in delay_fns] for t in ts]).reshape(n + 1, len(delay_fns))


def _delayed(buf: np.ndarray, i: int, T: float, dt: float) -> np.ndarray:
    s = i - T / dt  # fractional index of t_i - T
    if s <= 0.0:
        return buf[0]
    j = int(np.floor(s))
    f = s - j
    return buf[j] if f == 0.0 or j >= i else (1.0 - f) * buf[j] + f * buf[j + 1]


def simulate_error_system(
    L_classes: Sequence[np.ndarray],
    sigma: float,
    lam: float,
    delays: np.ndarray,
    dt: float,
    e0: np.ndarray,
    v0: np.ndarray,
    h_input: np.ndarray | None = None,
    stride: int = 10,
) -> SimResult:
    """Simulate (22): e' = v - sigma sum_a L_a e(t-T_a), v' = -lam sum_a L_a v(t-T_a) + h.

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians L_{1,a}.
    sigma, lam : float
        Gains.
    delays : (n_steps + 1, X) ndarray
        T_a(t_i) from :func:`delay_grid`.
    dt : float
        Step.
    e0, v0 : (m, d) arrays
        Initial errors (constant initial functions).
    h_input : (n_steps + 1, m, d) ndarray, optional
        Input of the v-equation (the lower block of H(t)); zero when None.
    stride : int
        Keep one sample in ``stride``.

    Returns
    -------
    SimResult
    """
    Ls = [np.asarray(L, dtype=float) for L in L_classes]
    n = delays.shape[0] - 1
    e_buf = np.empty((n + 1,) + np.shape(e0))
    v_buf = np.empty_like(e_buf)
    e_buf[0], v_buf[0] = e0, v0
    for i in range(n):
        de = v_buf[i].copy()
        dv = np.zeros_like(de) if h_input is None else h_input[i].copy()
        for a, L in enumerate(Ls):
            T = delays[i, a]
            de -= sigma * (L @ _delayed(e_buf, i, T, dt))
            dv -= lam * (L @ _delayed(v_buf, i, T, dt))
        e_buf[i + 1] = e_buf[i] + dt * de
        v_buf[i + 1] = v_buf[i] + dt * dv
        if not np.isfinite(e_buf[i + 1]).all() or np.abs(e_buf[i + 1]).max() > 1e12:
            e_buf[i + 1 :] = np.inf
            v_buf[i + 1 :] = np.inf
            break
    idx = np.arange(0, n + 1, stride)
    axes = tuple(range(1, e_buf.ndim))
    return SimResult(
        t=idx * dt,
        e_norm=np.sqrt((e_buf[idx] ** 2).sum(axis=axes)),
        v_norm=np.sqrt((v_buf[idx] ** 2).sum(axis=axes)),
    )


def simulate_delayed(
    L_classes: Sequence[np.ndarray], k: float, delays: np.ndarray, dt: float, x0: np.ndarray, stride: int = 10
) -> SimResult:
    """Simulate the reduced system x' = -k sum_a L_a x(t - T_a(t)) (returned as ``v_norm``)."""
    zero = np.zeros_like(np.asarray(x0, dtype=float))
    res = simulate_error_system(L_classes, 0.0, k, delays, dt, zero, np.asarray(x0, dtype=float), None, stride)
    # the e-channel integrates x here and carries no information: report x only
    return SimResult(t=res.t, e_norm=np.zeros_like(res.v_norm), v_norm=res.v_norm)
