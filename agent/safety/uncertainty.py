"""Estimates of the model error Delta in psi' (52) for the CBF variants.

Each estimator returns, per barrier row, ``(Delta_hat, N)``: the row of the QP
becomes ``g . tau <= u - f - Delta_hat - N``.

* :class:`DisturbanceObserver` -- OB-CBF, the observer (53) with the quantified
  bound N(t) = eps0 e^{-k1 t} + l/k1 of Lemma 3 (54)-(55).
* :func:`robust_rows` -- R-CBF (ref. [45]): the condition for every parameter
  vector of a grid over the known box (:func:`worst_case_bound` is the cruder
  bound of |Delta| over the parameter and torque boxes, kept for comparison).
* :class:`GPResidual` -- GP-CBF (ref. [47]): a Gaussian process on the
  acceleration residual ddq - ddq_nominal(q, dq, tau); Delta_hat = c . mu,
  N = beta |c| sigma.  Exact GP on a sliding window: O(n^3) per step.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from plant.models import ELModel

__all__ = ["DisturbanceObserver", "worst_case_bound", "robust_rows", "input_sensitivity", "parameter_grid", "GPResidual"]


class DisturbanceObserver:
    """Observer (53): Delta_hat = k1 psi - eta,  eta' = k1 (f + g.tau + Delta_hat).

    Discretised with forward Euler at the control period; eta starts at
    k1 psi(0) so that Delta_hat(0) = 0.
    """

    def __init__(self, n_rows: int, k1: float, eps0: float, l_delta: float) -> None:
        self.k1 = float(k1)
        self.eps0 = float(eps0)
        self.l_delta = float(l_delta)
        self.eta = np.zeros(n_rows)
        self.started = False

    def estimate(self, psi: np.ndarray, t: float) -> tuple[np.ndarray, float]:
        if not self.started:
            self.eta = self.k1 * psi
            self.started = True
        delta_hat = self.k1 * psi - self.eta
        n_t = self.eps0 * math.exp(-self.k1 * t) + self.l_delta / self.k1
        return delta_hat, n_t

    def update(self, f: np.ndarray, g: np.ndarray, tau: np.ndarray, delta_hat: np.ndarray, dt: float) -> None:
        self.eta = self.eta + dt * self.k1 * (f + g @ tau + delta_hat)


def parameter_grid(bounds: np.ndarray, points: int = 3) -> np.ndarray:
    """Grid over the parameter box (points per axis), shape (points**p, p)."""
    axes = [np.linspace(lo, hi, points) for lo, hi in bounds]
    return np.array(list(itertools.product(*axes)))


def worst_case_bound(
    model: ELModel,
    q: np.ndarray,
    dq: np.ndarray,
    c: np.ndarray,
    minv_nom: np.ndarray,
    h_nom: np.ndarray,
    grid: np.ndarray,
    tau_max: float,
) -> np.ndarray:
    """sup |Delta| per row over the parameter grid and the torque box.

    Delta = c . (ddq_true - ddq_nom) = c . [(M^{-1} - Mbar^{-1}) tau - (M^{-1} h - Mbar^{-1} hbar)],
    linear in tau, so its sup over |tau_j| <= tau_max is |c.(M^{-1}-Mbar^{-1})|_1 tau_max + |c.(...)|.
    """
    minv, h = model.minv_h_many(q, dq, grid)
    dm = np.einsum("kd,gde->gke", c, minv - minv_nom)  # (G, nb, d)
    drift = np.einsum("gde,ge->gd", minv, h) - minv_nom @ h_nom  # (G, d)
    return (np.abs(dm).sum(axis=2) * tau_max + np.abs(drift @ c.T)).max(axis=0)


def robust_rows(
    model: ELModel,
    q: np.ndarray,
    dq: np.ndarray,
    c: np.ndarray,
    f_nom: np.ndarray,
    u: np.ndarray,
    minv_nom: np.ndarray,
    h_nom: np.ndarray,
    grid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """R-CBF rows: the barrier condition for every parameter vector of the grid.

    psi' under parameters theta is f_theta + c M_theta^{-1} tau with
    f_theta = f_nom - c (M_theta^{-1} h_theta - Mbar^{-1} hbar); requiring psi' <= u for
    all grid points gives (G * nb) rows ``g_theta . tau <= u - f_theta``.  This is the
    worst case over the parameter box (ref. [45]) with the torque dependence of the
    model error kept exact instead of bounded over the whole torque box.
    """
    minv, h = model.minv_h_many(q, dq, grid)
    g = np.einsum("kd,gde->gke", c, minv)  # (G, nb, d)
    acc0 = np.einsum("gde,ge->gd", minv, h) - minv_nom @ h_nom  # (G, d)
    f = f_nom[None, :] - acc0 @ c.T  # (G, nb)
    return g.reshape(-1, c.shape[1]), (u[None, :] - f).reshape(-1)


def input_sensitivity(model: ELModel, q: np.ndarray, dq: np.ndarray, c: np.ndarray, minv_nom: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """W (nb, d): |dDelta_k / dtau_j| <= W_kj over the parameter grid.

    Delta_k(tau) - Delta_k(tau') = c_k (M^{-1} - Mbar^{-1}) (tau - tau'), so an
    estimate of Delta made at the last applied torque tau' is off by at most
    W_k . |tau - tau'| at the new torque -- the part of Delta that the observer
    (53) cannot see, because with only the nominal M known Delta depends on tau.
    """
    minv, _ = model.minv_h_many(q, dq, grid)
    return np.abs(np.einsum("kd,gde->gke", c, minv - minv_nom)).max(axis=0)


class GPResidual:
    """Exact GP regression of the acceleration residual on a sliding window.

    Inputs z = (q, dq, tau), squared-exponential kernel with one length scale
    (on standardised inputs), independent outputs sharing the kernel.
    """

    def __init__(self, dof: int, window: int, lengthscale: float, noise: float, beta: float) -> None:
        self.dof = dof
        self.window = int(window)
        self.ell2 = float(lengthscale) ** 2
        self.noise = float(noise)
        self.beta = float(beta)
        self.Z: list[np.ndarray] = []
        self.R: list[np.ndarray] = []
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def observe(self, q: np.ndarray, dq: np.ndarray, dt: float, model: ELModel, theta_nom: np.ndarray) -> None:
        """Add the residual of the last interval, measured by finite differences of dq."""
        if self._prev is not None:
            q0, dq0, tau0, acc_nom = self._prev
            resid = (dq - dq0) / dt - acc_nom
            if np.all(np.isfinite(resid)):
                self.Z.append(np.concatenate([q0, dq0, tau0]))
                self.R.append(resid)
                if len(self.Z) > self.window:
                    self.Z.pop(0)
                    self.R.pop(0)

    def remember(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, acc_nom: np.ndarray) -> None:
        self._prev = (q.copy(), dq.copy(), tau.copy(), acc_nom.copy())

    def predict(self, z: np.ndarray, n_tau: int) -> tuple[np.ndarray, float, np.ndarray]:
        """Posterior mean (d,), standard deviation and the Jacobian d mean / d tau (d, n_tau) at z.

        Inputs are standardised over the window and outputs normalised by their
        spread, so the kernel has unit signal variance; ``tau`` is the last
        ``n_tau`` entries of z.  The Jacobian lets the QP use the GP's prediction
        of the model error *at the new torque* (linearised about z), instead of
        the error at the last torque.
        """
        d = self.dof
        if len(self.Z) < 2:
            return np.zeros(d), 1.0e3, np.zeros((d, n_tau))
        Z = np.array(self.Z)
        R = np.array(self.R)
        mu_z = Z.mean(axis=0)
        sd_z = Z.std(axis=0) + 1e-6
        Zs = (Z - mu_z) / sd_z
        zs = (z - mu_z) / sd_z
        r_mean = R.mean(axis=0)
        r_sd = R.std(axis=0) + 1e-9
        d2 = ((Zs[:, None, :] - Zs[None, :, :]) ** 2).sum(-1)
        K = np.exp(-0.5 * d2 / self.ell2)
        K[np.diag_indices_from(K)] += self.noise
        L = np.linalg.cholesky(K)  # the O(n^3) step
        alpha = np.linalg.solve(L.T, np.linalg.solve(L, (R - r_mean) / r_sd))  # (n, d)
        diff = zs - Zs  # (n, p)
        k = np.exp(-0.5 * (diff**2).sum(-1) / self.ell2)
        mean = r_mean + r_sd * (k @ alpha)
        v = np.linalg.solve(L, k)
        var = max(1.0 - float(v @ v), 0.0)
        # d k_i / d z = -k_i (zs - Zs_i) / ell^2 / sd_z
        dk = -(k[:, None] * diff[:, -n_tau:]) / self.ell2 / sd_z[-n_tau:]  # (n, n_tau)
        jac = r_sd[:, None] * (alpha.T @ dk)  # (d, n_tau)
        return mean, math.sqrt(var) * float(r_sd.max()), jac
