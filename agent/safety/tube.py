r"""The tracking tube: a rigorous offline bound on ``|q - r|`` for the tracking law of
:mod:`agent.law.tracking` over the whole parameter box, with the torque held over each period.

The law (the paper's (11)-(12) with zeta replaced by the reference r)::

    e = q - r,  y = r' - lam e,  x = r'' - lam (dq - r'),  s = dq - y = e' + lam e,
    tau_k = Y(q_k, dq_k, x_k, y_k) theta_hat_k - k H(q_k) s_k,   H(q) = M(q, theta_c),

held over ``[t_k, t_k + T)``; theta_hat is projected onto the box, so theta_hat and the true
theta both lie in the box at all times.  The reference has ``|r'| <= v``, ``|r''| <= a`` and r''
constant between ticks.  The follower starts on its reference: e(0) = 0, s(0) = 0.

Proof sketch (all sups below are over q, theta, theta_hat in the box, theta~ = theta_hat - theta
in [-w, w], w the box widths).

1. Error dynamics.  With Y theta = M x + C y + G and dq = y + s, ``M s' + C s = tau - Y theta``.
   The energy ``V = 1/2 s^T M s`` has ``V' = s^T (tau - Y theta)`` because ``M' - 2C`` is skew
   (Property 1; for planar2 and pointmass ``M' = C + C^T``).
2. Sampled feedback as a quadratic form, not as a disturbance.  Since x = r'' - lam s + lam^2 e,
   ``Y theta = -lam M s + f(theta)`` with ``f(theta) = M(theta)(r'' + lam^2 e) + C(theta) y + G(theta)``,
   so ``tau_k = -K_k s_k + f_k(theta_hat)`` with the effective gain ``K = k H + lam M(theta_hat)``, and
   ``tau_k - Y theta = -K_k s_k + lam M s + df``,  ``df = f_k(theta_hat) - f(t; theta)``.
3. One period.  With u = s - s_k, ``M u' = -K_k s_k + lam M s + df - C s``, and integrating by parts,
   ``V(t_k + tau) - V_k = -tau s_k^T [(1 - tau Gx/2) K_k - lam M_k] s_k + 2 lam int (V - V_k) + R``
   where ``Gx`` bounds ``eig(M(q')^{-1} K(q))`` for q' within one period of q (the sampled loop's
   gain; ``Gx = sup eig(M^{-1} K) + |dK/dq2| T dq_max / m_lo``) and
   ``|R| <= tau (s_max df_max + tau/2 (df_max + C_s) sqrt(Gx/m_lo) S_K + lam tau/2 S_K^2)``,
   ``S_K = sqrt(2 Gx Vbar)`` bounding ``|s|_K``.  If ``(1 - T Gx/2) K - lam M >= kappa H`` with
   kappa > 0 (checked at the vertices, see 6) and ``H >= gamma M``, then
   ``V_{k+1} <= (1 - 2 T kappa gamma) V_k + T P``, ``P = P1 + 2 lam G_int``, so every tick has
   ``V_k <= P / (2 kappa gamma)``, and inside a period ``V - V_k <= G_int = T P1 / (1 - 2 lam T)``.
4. The disturbance df (theta_hat stays in the box by the projection): at the tick it is
   ``M(theta~)(r'' + lam^2 e) + C(theta~) y + G(theta~)``, bounded by ``|M(theta~)| (a + lam s_max)
   + w_2 n_N dq_max y_max + |G(theta~)|``; over the period the zero-order hold adds
   ``T sup |d f/dt|`` (r''' = 0 between ticks): ``L_M dq_max (a + lam s_max) + 2 m_hi lam^2 s_max
   + a2 n_N (dq_max^2 y_max + Q y_max + dq_max x_max)`` with the acceleration bound
   ``Q >= |q''| = |x + s'|``, solved jointly with df_max (both linear in each other).
5. Fixed point.  Inside the tube ``|s| <= s_max = sqrt(2 Vbar / m_lo)``, ``|e| <= s_max / lam``
   (e' = -lam e + s, e(0) = 0), ``|y| <= v + s_max``, ``|dq| <= v + 2 s_max``,
   ``|x| <= a + 2 lam s_max``.  The bound ``Vbar' = F(Vbar) = P/(2 kappa gamma) + G_int`` grows
   with Vbar; iterate from 0.  If the iteration converges and ``F(V') < V'`` at a V' just above
   the limit, no trajectory can reach V' (first exit time argument), hence
   ``|q - r| <= rho = s_max / lam`` for all t, between ticks too.
6. Rigorous sups.  theta enters M, C, G linearly, and for planar2 q only through c = cos q2
   (|sin q2| <= 1 bounds the Coriolis terms).  lambda_max of an affine symmetric matrix is convex,
   lambda_min concave, so their extremes over a box are at vertices; the generalised eigenvalues
   ``max_u u^T A u / u^T B u`` of pencils with A, B affine in one variable are linear-fractional in
   it (monotone) or convex (1/affine), so they too are extreme at the ends: every sup here is
   exact at c = +-1 and the box vertices, no grid needed.
7. Torque demand: ``|tau| <= m_hi x_max + a2 n_N dq_max y_max + g_hi + k h_hi s_max``; the
   certificate requires it <= tau_max (2-norm, so every component is within the limit), and the
   sampled loop ``k T sup eig(M^{-1} H) < 1`` (the contract's sampled_gain), and kappa > 0.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from plant.models import ELModel

__all__ = ["TrackingGains", "ReferenceLimits", "TubeCertificate", "BoxTerms", "box_terms", "certify_tube",
           "choose_gains"]

_SQ2P1 = 1.0 + math.sqrt(2.0)  # || [[2, 1], [1, 0]] ||_2: the q2-derivative of planar2's M per unit a2


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the tracking law: k (inertia-weighted damping, 1/s), lam (1/s), Xi (adaptation)."""

    k: float
    lam: float
    Xi: float = 0.05


@dataclass(frozen=True)
class ReferenceLimits:
    """Bounds of the reference: |r'| <= v_max, |r''| <= a_max (2-norms)."""

    v_max: float
    a_max: float


@dataclass(frozen=True)
class TubeCertificate:
    """Result of :func:`certify_tube`.  ``ok`` only if every check holds; ``reasons`` names the failures.

    ``terms`` holds the per-period contributions at the fixed point (for reports: which term dominates).
    """

    ok: bool
    rho: float
    s_max: float
    dq_max: float
    tau_demand: float
    sampled_gain: float
    reasons: tuple[str, ...]
    terms: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class BoxTerms:
    """Gain-independent sups over the box (see the module docstring, 6)."""

    m_lo: float  # inf lambda_min M
    m_hi: float  # sup lambda_max M
    h_lo: float  # inf lambda_min H
    h_hi: float  # sup lambda_max H
    gamma_hm: float  # sup eig(M^{-1} H)
    gamma_lo: float  # inf eig(M^{-1} H)
    n_mt: float  # sup |M(theta~)|
    a2_hi: float  # Coriolis coefficient sup |a2| (0 without Coriolis)
    a2_w: float  # its width (theta~)
    a2_c: float  # at theta_c
    g_hi: float  # sup |G(theta)|
    g_w: float  # sup |G(theta~)|
    n_n: float  # sup_{|u| = 1} ||N(u)||, C(q, u, theta) v = a2 sin q2 N(u) v


def _vertices(box: np.ndarray) -> np.ndarray:
    return np.array(list(itertools.product(*[(float(lo), float(hi)) for lo, hi in box])))


def _configs(model: ELModel) -> list[np.ndarray]:
    """Configurations where the sups over q are attained: c = cos q2 = +-1 for planar2, any q otherwise."""
    if model.name == "planar2":
        return [np.array([0.0, 0.0]), np.array([0.0, math.pi])]
    if model.name == "pointmass":
        return [np.zeros(2)]
    raise ValueError(f"tube: no bounds for model {model.name!r}")


def _n_n(grid: int) -> float:
    """sup over unit u of ||[[-u2, -(u1+u2)], [u1, 0]]||_2 on a grid, padded by its Lipschitz constant sqrt(3)."""
    ph = np.linspace(0.0, math.pi, grid + 1)  # N(-u) = -N(u): half a circle suffices
    best = 0.0
    for p in ph:
        u1, u2 = math.cos(p), math.sin(p)
        best = max(best, float(np.linalg.norm(np.array([[-u2, -(u1 + u2)], [u1, 0.0]]), 2)))
    return best + math.sqrt(3.0) * 2.0 * math.sin(math.pi / (2.0 * grid)) / 2.0


def _gen_eigs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of b^{-1} a for symmetric 2x2 a and positive definite b; stacks (..., 2, 2).

    The roots of det(a - mu b) = 0, real because b^{-1} a is similar to a symmetric matrix.
    """
    a11, a12, a22 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 1]
    b11, b12, b22 = b[..., 0, 0], b[..., 0, 1], b[..., 1, 1]
    db = b11 * b22 - b12 * b12
    tr = (a11 * b22 + a22 * b11 - 2.0 * a12 * b12) / db
    da = (a11 * a22 - a12 * a12) / db
    root = np.sqrt(np.maximum(tr * tr / 4.0 - da, 0.0))
    return np.stack([tr / 2.0 - root, tr / 2.0 + root], axis=-1)


def box_terms(model: ELModel, box: np.ndarray, theta_c: np.ndarray, grid: int = 256) -> BoxTerms:
    """The gain-independent sups of the bound over ``box`` (raises ValueError if M is not positive definite)."""
    box = np.asarray(box, dtype=float)
    verts, w = _vertices(box), box[:, 1] - box[:, 0]
    dverts = _vertices(np.stack([-w, w], axis=1))
    cfg = _configs(model)
    m_lo, m_hi, h_lo, h_hi, g_up, g_dn, n_mt = math.inf, 0.0, math.inf, 0.0, 0.0, math.inf, 0.0
    for q in cfg:
        H = model.M(q, theta_c)
        eh = np.linalg.eigvalsh(H)
        h_lo, h_hi = min(h_lo, eh[0]), max(h_hi, eh[-1])
        for th in verts:
            Mv = model.M(q, th)
            em = np.linalg.eigvalsh(Mv)
            m_lo, m_hi = min(m_lo, em[0]), max(m_hi, em[-1])
            if em[0] <= 0.0:
                continue
            ge = _gen_eigs(H, Mv)
            g_up, g_dn = max(g_up, ge[-1]), min(g_dn, ge[0])
        for dth in dverts:
            n_mt = max(n_mt, float(np.max(np.abs(np.linalg.eigvalsh(model.M(q, dth))))))
    if m_lo <= 0.0 or h_lo <= 0.0:
        raise ValueError(f"inertia not positive definite over the box (min eigenvalue {m_lo:.3g})")
    z = np.zeros(2)
    g_hi = max(float(np.linalg.norm(model.G(z, th))) for th in verts)
    g_w = max(float(np.linalg.norm(model.G(z, th))) for th in dverts)
    if model.name == "planar2":
        a2_hi, a2_w, a2_c, n_n = float(np.max(np.abs(box[1]))), float(w[1]), abs(float(theta_c[1])), _n_n(grid)
    else:
        a2_hi = a2_w = a2_c = n_n = 0.0
    return BoxTerms(m_lo, m_hi, h_lo, h_hi, g_up, g_dn, n_mt, a2_hi, a2_w, a2_c, g_hi, g_w, n_n)


def _pencil_terms(model: ELModel, box: np.ndarray, theta_c: np.ndarray, k: float, lam: float) -> np.ndarray:
    """Per (config, theta, theta_hat) vertex: the matrices K = k H + lam M(theta_hat), M(theta) and H."""
    verts = _vertices(box)
    out = []
    for q in _configs(model):
        H = model.M(q, theta_c)
        for th, thh in itertools.product(verts, verts):
            out.append((k * H + lam * model.M(q, thh), model.M(q, th), H))
    return np.array(out)  # (n, 3, 2, 2)


def _gamma_k(mats: np.ndarray) -> float:
    return float(np.max(_gen_eigs(mats[:, 0], mats[:, 1])[:, 1]))


def _kappa(mats: np.ndarray, factor: float, lam: float) -> float:
    """min eig of the pencil ((factor K - lam M), H) over the vertices (concave / linear-fractional)."""
    return float(np.min(_gen_eigs(factor * mats[:, 0] - lam * mats[:, 1], mats[:, 2])[:, 0]))


def certify_tube(model: ELModel, box: np.ndarray, theta_c: np.ndarray, gains: TrackingGains,
                 limits: ReferenceLimits, T: float, tau_max: float, substeps: int = 256,
                 drop: tuple[str, ...] = ()) -> TubeCertificate:
    """Certify ``|q - r| <= rho`` and ``|tau| <= tau_demand <= tau_max`` (module docstring).

    Parameters
    ----------
    model, box, theta_c
        Plant structure, the (p, 2) parameter box, the parameters of H (the box centre).
    gains, limits, T, tau_max
        The law's gains, the reference bounds, the control period (s) and the torque limit.
    substeps
        Resolution of the one padded grid (the Coriolis constant n_N over unit velocities).
    drop
        Terms to leave out ("zoh", "disturbance"): an UNSOUND certificate, for tests that show
        the brute-force check catches a missing term.  Never used outside tests.
    """
    box = np.asarray(box, dtype=float)
    theta_c = np.asarray(theta_c, dtype=float)
    k, lam, v, a = gains.k, gains.lam, limits.v_max, limits.a_max
    reasons: list[str] = []
    try:
        bt = box_terms(model, box, theta_c, substeps)
    except ValueError as exc:
        return TubeCertificate(False, math.inf, math.inf, math.inf, math.inf, math.inf, (str(exc),))
    sampled_gain = k * T * bt.gamma_hm
    if sampled_gain >= 1.0:
        reasons.append(f"sampled loop not stable: k T sup eig(M^-1 Mhat) = {sampled_gain:.3g} >= 1")
    if 2.0 * lam * T >= 1.0:
        reasons.append(f"lam T = {lam * T:.3g} >= 1/2")
    mats = _pencil_terms(model, box, theta_c, k, lam)
    gk = _gamma_k(mats)
    zoh = 0.0 if "zoh" in drop else 1.0
    dist = 0.0 if "disturbance" in drop else 1.0
    dk = _SQ2P1 * (k * bt.a2_c + lam * bt.a2_hi)  # |dK/dq2|
    m_lo, nC = bt.m_lo, bt.a2_hi * bt.n_n

    def step(vb: float) -> tuple[float, dict[str, float]] | None:
        s_max = math.sqrt(2.0 * vb / m_lo)
        y_m, dq_m, x_m = v + s_max, v + 2.0 * s_max, a + 2.0 * lam * s_max
        gx = gk + dk * T * dq_m / m_lo
        factor = 1.0 - zoh * T * gx / 2.0
        if factor <= 0.0:
            return None
        kap = _kappa(mats, factor, lam)
        if kap <= 0.0:
            return None
        s_k = math.sqrt(2.0 * gx * vb)
        c_s = nC * dq_m * s_max
        a_theta = dist * (bt.n_mt * (a + lam * s_max) + bt.a2_w * bt.n_n * dq_m * y_m + bt.g_w)
        a_rate = zoh * (_SQ2P1 * bt.a2_hi * dq_m * (a + lam * s_max) + 2.0 * bt.m_hi * lam * lam * s_max
                        + nC * (dq_m * dq_m * y_m + dq_m * x_m))
        q0 = x_m + math.sqrt(gx / m_lo) * s_k + c_s / m_lo + lam * s_max
        den = 1.0 - T * zoh * nC * y_m / m_lo
        if den <= 0.0:
            return None
        df = (a_theta + T * a_rate + T * zoh * nC * y_m * q0) / den
        p_dist = s_max * df
        p_zoh = zoh * (T / 2.0) * ((df + c_s) * math.sqrt(gx / m_lo) * s_k + lam * s_k * s_k)
        p1 = p_dist + p_zoh
        g_int = T * p1 / (1.0 - 2.0 * lam * T)
        p = p1 + 2.0 * lam * g_int
        rate = 2.0 * kap * bt.gamma_lo
        v_tick = p / rate if T * rate <= 1.0 else T * p
        return v_tick + g_int, {"disturbance": p_dist, "zoh": p_zoh, "intersample": 2.0 * lam * g_int,
                                "kappa": kap, "Gx": gx}

    # Any V' with F(V') < V' bounds V for all t (first exit argument; V(0) = 0 < V').  F is
    # monotone: from the smallest grid point with F(V) < V the iterates decrease to the
    # attracting fixed point; V' is taken just above it and checked again.
    start = None
    for vb in np.geomspace(1e-14, 1e8, 45):
        out = step(float(vb))
        if out is not None and out[0] < vb:
            start = float(vb)
            break
    if start is None:
        reasons.append("tube fixed point does not converge (disturbance outgrows the damping, or the sampled "
                       "loop with the lam feedback is not contractive)")
        return TubeCertificate(False, math.inf, math.inf, math.inf, math.inf, sampled_gain, tuple(reasons))
    vbar = start
    for _ in range(500):
        out = step(vbar)
        assert out is not None  # F is finite at and below a point where it was finite
        nv, res = out
        if nv >= vbar * (1.0 - 1e-9):
            break
        vbar = nv
    vbar = max(vbar * (1.0 + 1e-6), 1e-300)
    out = step(vbar)
    for _ in range(3000):  # guard the last step (rounding): move up towards the grid point, known good
        if out is not None and out[0] < vbar:
            break
        vbar = min(vbar * 1.5, start)
        out = step(vbar)
    assert out is not None and out[0] < vbar
    res = out[1]
    s_max = math.sqrt(2.0 * vbar / m_lo)
    dq_m, x_m, y_m = v + 2.0 * s_max, a + 2.0 * lam * s_max, v + s_max
    tau_d = bt.m_hi * x_m + nC * dq_m * y_m + bt.g_hi + k * bt.h_hi * s_max
    if tau_d > tau_max:
        reasons.append(f"torque demand {tau_d:.4g} > tau_max {tau_max:.4g}")
    return TubeCertificate(not reasons, s_max / lam, s_max, dq_m, tau_d, sampled_gain, tuple(reasons),
                           tuple(sorted(res.items())))


def choose_gains(model: ELModel, box: np.ndarray, T: float, limits: ReferenceLimits, tau_max: float,
                 theta_c: np.ndarray | None = None, Xi: float = 0.05) -> TrackingGains:
    """The (k, lam) of smallest certified rho (a grid search; k T sup eig(M^-1 Mhat) < 1 by construction).

    Without any certified pair it returns the pair of smallest rho with a stable sampled loop
    (its certificate then says why it fails).
    """
    box = np.asarray(box, dtype=float)
    tc = box.mean(axis=1) if theta_c is None else np.asarray(theta_c, dtype=float)
    bt = box_terms(model, box, tc)
    k_top = 0.98 / (T * bt.gamma_hm)
    best: tuple[float, float, TrackingGains] | None = None
    for fk in (0.2, 0.35, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        for lam in np.geomspace(0.1, 0.45 / T, 24):
            g = TrackingGains(k=fk * k_top, lam=float(lam), Xi=Xi)
            c = certify_tube(model, box, tc, g, limits, T, tau_max, substeps=64)
            key = (0.0 if c.ok else 1.0, c.rho)
            if math.isfinite(c.rho) and (best is None or key < best[:2]):
                best = (key[0], key[1], g)
    if best is None:
        return TrackingGains(k=0.5 * k_top, lam=1.0, Xi=Xi)
    return best[2]
