r"""The tracking tube of the feedforward + PD law (:mod:`agent.law.tracking_pd`): a rigorous offline
bound on ``|q - r|`` over the whole parameter box, with the torque held over each period.

The law, with ``u = k_d e' + k_p e``, ``H(q) = M(q, theta_c)``, held over ``[t_k, t_k + T)``::

    tau_k = M(q_k, theta_hat) r'' + C(q_k, dq_k, theta_hat) r'_k + G(theta_hat) - H_k u_k

theta_hat stays in the box (projection), so does the true theta; r'' is constant over a period,
``|r'| <= v``, ``|r''| <= a``, and the follower starts on its reference (e = e' = 0).  All sups are
over q, theta, theta_hat in the box, theta~ = theta_hat - theta in [-w, w].

1. Error dynamics.  With ``Y theta = M x + C y + G`` and ``dq = r' + e'``, over a period
   ``M e'' + C e' = -H_k u_k + D(t)``, ``D = ff_k(theta_hat) - ff(t; theta)``,
   ``ff(t; theta) = M(q, theta) r'' + C(q, dq, theta) r' + G(theta)``.  At the tick D is the estimate's
   error ``D_k = M(theta~) r'' + C(q_k, dq_k, theta~) r'_k + G(theta~)``, ``|D_k| <= |M(theta~)| a + w_2 n_N |dq| v
   + |G(theta~)|``; over the period the hold adds ``D_k - D = ff(t) - ff_k = (M - M_k) r''
   + a_2 (sin q2 - sin q2_k) N(dq) r' + C(q_k, r')(r' - r'_k) + C(q_k, dq_k)(r' - r'_k) + C(q_k, r')(e' - e'_k)``
   (C(q, w) v = C(q, v) w for planar2), so ``|D - D_k| <= h_0 + |C(q_k, r')(e' - e'_k)|`` with
   ``h_0 = L_M Dq a + a_2 n_N (Dq |dq| v + T a v + T a |dq|)`` (Dq = T dq_max bounds |q2 - q2_k|); the last
   term, kept in the M metric, is ``<= c_N v T sup |e''|_{M_k}`` (sup |e''| solved jointly with it).
2. Lyapunov function ``V = 1/2 e'^T M e' + 1/2 k_p e^T H e + eps e^T M e'`` (M = M(q, theta)).  With
   ``H >= gamma_lo M`` and ``sigma = eps / sqrt(k_p gamma_lo) < 1``: ``|e'|_M <= B_v = sqrt(2V/(1-sigma^2))``,
   ``|e|_H <= B_a = sqrt(2V/(k_p (1-sigma^2)))``, ``|e| <= B_a / sqrt(h_lo)``.  By ``M' = C + C^T``
   (skew symmetry) the Coriolis force on e' does no work on V:
   ``V' = Phi_k(x) + (e' + eps e)^T (D - D_k) + eps (C e)^T e' + 1/2 k_p e^T H' e + k_p e^T (H - H_k) e'
   + eps e'^T (M - M_k) e'``, where ``Phi_k(x) = (e' + eps e)^T (D_k - H_k u_k) + k_p e^T H_k e' + eps e'^T M_k e'``
   is the derivative of the frozen ``W_k`` (V with M_k, H_k) along the frozen loop ``M_k e'' = D_k - H_k u_k``.
3. The frozen sampled loop, exactly.  In ``z = M_k^{1/2} e`` the frozen loop is ``z'' = -S (k_d z'_k + k_p z_k) + f``,
   ``S = M_k^{-1/2} H_k M_k^{-1/2}`` with spectrum in [gamma_lo, gamma_hi] (the pencil (H, M)), ``f = M_k^{-1/2} D_k``,
   ``|f| <= phi = |D_k| / sqrt(m_lo)``.  W_k splits into modes ``1/2 b^2 + 1/2 k_p g a^2 + eps a b`` and each
   mode's one-period map is ``x(tau) = A(tau) x_k + B(tau) f_i``, ``B = (tau^2/2, tau)``, polynomial in (tau, g).
   :func:`mode_rate` checks ``A(tau)^T P A(tau) <= (1 - c tau) P`` for all tau in [0, T] and g in
   [gamma_lo, gamma_hi] (the matrix divided by tau, a polynomial with monotone monomials on boxes: a rigorous
   interval enclosure on a subdivision) and returns the largest such c (bisection): the sampled loop's
   stability and decay.  By Minkowski in the P norm ``sqrt(W_k(x_f(tau))) <= sqrt((1 - c tau) V_k) + beta(tau) phi``,
   ``beta(tau)^2 = sup_g B^T P B = 1/2 (k_p gamma_hi tau^4 / 4 + eps tau^3 + tau^2)``.
4. The true path deviates from the frozen one by ``eps_acc = e'' - e''_f`` with
   ``|eps_acc|_{M_k} <= E = zeta_M (|D - D_k|_{M^-1} + c_N |dq| B_v) + delta_M (gamma_hi |u_k|_{M_k} + phi)``,
   ``zeta_M = exp(kappa_M Dq / 2)``, ``delta_M = exp(kappa_M Dq) - 1`` (``kappa_M = sup |eig(M^-1 dM/dq2)|``,
   so ``M(q) / M_k`` lies in ``exp(+-kappa_M Dq)``), ``c_N = sup ||M^-1/2 C(q, u) M^-1/2|| / |u|``.  Phi_k is
   quadratic, so with ``|De'|_{M_k} <= s E``, ``|De|_{M_k} <= s^2 E/2``
   ``Dev(tau) = int_0^tau (Phi_k(x) - Phi_k(x_f)) <= tau^2/2 E G1 + tau^3/6 E G2 + eps tau^3/3 E^2``,
   ``G1 = gamma_hi (k_d B_v + k_p T Bf) + phi + 2 eps Bf``, ``Bf = zeta_M B_v + T E``,
   ``G2 = gamma_hi (eps |u|_M + k_p zeta_M B_v) + eps phi``.
5. The other terms of V' per unit time: ``P_hold = min(B_v |D - D_k|_{M^-1} + eps B_a |D - D_k|_{H^-1},
   sqrt(2V) |D - D_k|_{M^-1})`` (in z = M^1/2 e, ``V = 1/2 |z' + eps z|^2 + 1/2 z^T (k_p S - eps^2) z``, so
   ``|z' + eps z| <= sqrt(2V)``), ``P_C = eps c_N |dq| B_v B_a / sqrt(gamma_lo)``,
   ``P_H = 1/2 k_p kappa_H |dq| B_a^2``, ``P_var = k_p delta_H zeta_H zeta_M sqrt(gamma_hi) B_a B_v
   + eps delta_M zeta_M^2 B_v^2``.
6. One period: ``V(t_k + tau) <= (sqrt((1 - c tau) V_k) + beta(tau) phi)^2 + tau Q``,
   ``Q = P_hold + P_C + P_H + P_var + Dev(T)/T`` (Dev(tau)/tau grows with tau).  Ticks: with s the positive root
   of ``c T s^2 - 2 sqrt(1 - c T) beta(T) phi s - (beta(T)^2 phi^2 + T Q) = 0`` (c T < 1), V_k <= s^2 by
   induction from V_0 = 0.  Between ticks ``V <= max_j (sqrt(1 - c tau_j) s + beta(tau_j+1) phi)^2 + tau_j+1 Q``
   over a grid of [0, T] (each factor is monotone on a piece).  F(Vbar) is the larger of the two.
7. First exit.  Every bound above holds while V <= Vbar on the period (the sups B_v, B_a, |dq| <= v + B_v /
   sqrt(m_lo), |u_k|_{M_k} <= k_d B_v + k_p B_a / sqrt(gamma_lo), sup |e''|_{M_k}), and F grows with Vbar.
   If ``F(V') < V'`` at some V' (F of 6 with the sups at V'), no trajectory from V(0) = 0 reaches V': at
   the first time V = V', the induction of 6 gives V <= F(V') < V'.  Hence ``|q - r| <= rho = B_a(V') / sqrt(h_lo)``.
8. Sups.  M is affine in theta and (planar2) in c = cos q2, so lambda_min / lambda_max and the pencil
   eigenvalues are extreme at the box vertices and c = +-1 (:func:`agent.safety.tube.box_terms`).  kappa_M,
   kappa_H, c_N depend on sin q2 too: over each of ``n_q`` subintervals of q2 in [0, pi] (M is even in
   q2) the factor |sin q2| is bounded by its sup there and the generalised eigenvalues of (A0, M(c)) by
   their values at the interval's two c ends (1 / affine is convex) and the vertices (linear-fractional).
9. Torque demand ``|tau| <= m_hi a + a2 n_N |dq| v + g_hi + min(h_hi |u|, sqrt(h_hi) |u|_H) <= tau_max``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from agent.safety.tube import BoxTerms, ReferenceLimits, TrackingGains, TubeCertificate, box_terms
from plant.models import ELModel

__all__ = ["PDTerms", "pd_terms", "mode_rate", "certify_tube_pd", "choose_gains_pd"]

_SQ2P1 = 1.0 + math.sqrt(2.0)  # || [[2, 1], [1, 0]] ||_2: the q2-derivative of planar2's M per unit a2 sin q2


@dataclass(frozen=True)
class PDTerms:
    """Gain-independent sups of the PD tube (module docstring, 8)."""

    bt: BoxTerms
    kappa_m: float  # sup |eig(M^-1 dM/dq2)|
    kappa_h: float  # sup |eig(H^-1 dH/dq2)|
    c_n: float  # sup ||M^-1/2 C(q, u) M^-1/2|| over unit u
    l_m: float  # sup ||dM/dq2||


def _eig2(m11: np.ndarray, m12: np.ndarray, m22: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mid, rad = (m11 + m22) / 2.0, np.sqrt(((m11 - m22) / 2.0) ** 2 + m12 * m12)
    return mid - rad, mid + rad


def _abs_gen_eig_a0(scale: np.ndarray, m11: np.ndarray, m12: np.ndarray, m22: np.ndarray) -> np.ndarray:
    """max |mu| with det(scale A0 - mu M) = 0, A0 = [[2, 1], [1, 0]] (M positive definite)."""
    db = m11 * m22 - m12 * m12
    tr = scale * (2.0 * m22 - 2.0 * m12) / db
    da = -scale * scale / db
    root = np.sqrt(np.maximum(tr * tr / 4.0 - da, 0.0))
    return np.maximum(np.abs(tr / 2.0 - root), np.abs(tr / 2.0 + root))


@functools.lru_cache(maxsize=64)
def _pd_terms_cached(name: str, box_key: tuple[float, ...], tc_key: tuple[float, ...], n_q: int,
                     model: ELModel) -> PDTerms:
    box = np.array(box_key).reshape(-1, 2)
    tc = np.array(tc_key)
    raw = box_terms(model, box, tc)
    bt = BoxTerms(*(float(x) for x in dataclasses.astuple(raw)))  # Python floats: the fixed point's hot loop
    if name != "planar2":  # pointmass: M, H constant, no Coriolis
        return PDTerms(bt, 0.0, 0.0, 0.0, 0.0)
    al = np.linspace(0.0, math.pi, n_q + 1)
    c_end = np.cos(al)  # the c = cos q2 ends of every subinterval
    s_sup = np.maximum(np.sin(al[:-1]), np.sin(al[1:]))
    s_sup[(al[:-1] <= math.pi / 2) & (al[1:] >= math.pi / 2)] = 1.0
    verts = np.array(list(itertools.product(*[(float(lo), float(hi)) for lo, hi in box])))
    a1, a2, a3 = (verts[:, i][:, None] for i in range(3))
    m11, m12, m22 = a1 + 2.0 * a2 * c_end, a3 + a2 * c_end, a3 + 0.0 * c_end  # (vertices, ends)
    lmin = _eig2(m11, m12, m22)[0]
    g_m = _abs_gen_eig_a0(np.abs(a2) + 0.0 * c_end, m11, m12, m22)
    lo_i = np.minimum(lmin[:, :-1], lmin[:, 1:]).min(axis=0)  # inf lambda_min M per subinterval
    if np.any(lo_i <= 0.0):
        raise ValueError("inertia not positive definite over the box")
    gm_i = np.maximum(g_m[:, :-1], g_m[:, 1:]).max(axis=0)
    h11, h12, h22 = tc[0] + 2.0 * tc[1] * c_end, tc[2] + tc[1] * c_end, tc[2] + 0.0 * c_end
    g_h = _abs_gen_eig_a0(abs(float(tc[1])) + 0.0 * c_end, h11, h12, h22)
    gh_i = np.maximum(g_h[:-1], g_h[1:])
    cn = _coriolis_norm(np.abs(a2) + 0.0 * c_end, m11, m12, m22)  # (vertices, ends)
    cn_i = np.maximum(cn[:, :-1], cn[:, 1:]).max(axis=0)
    return PDTerms(bt, float(np.max(s_sup * gm_i)), float(np.max(s_sup * gh_i)), float(np.max(s_sup * cn_i)),
                   _SQ2P1 * bt.a2_hi)


def _coriolis_norm(a2: np.ndarray, m11: np.ndarray, m12: np.ndarray, m22: np.ndarray, n_u: int = 96) -> np.ndarray:
    """sup over unit u of ||M^-1/2 (a2 N(u)) M^-1/2||, N(u) = [[-u2, -(u1 + u2)], [u1, 0]], per M (stacks).

    ``f(u) = ||M^-1/2 N(u) M^-1/2||`` is a norm of u, so ``f(u) <= f(u_j) + f_max |u - u_j|``: the max over
    ``n_u`` directions on half the circle (N(-u) = -N(u)) divided by ``1 - max |u - u_j|`` bounds the sup.
    For fixed unit vectors the quantity is ``a2 |y^T N x| / sqrt(x^T M x y^T M y)``: convex in c (1 / the
    geometric mean of two affine functions) and quasiconvex in theta, so vertices and c-ends suffice.
    """
    det = m11 * m22 - m12 * m12
    sq = np.sqrt(det)
    tr = np.sqrt(m11 + m22 + 2.0 * sq)  # M^1/2 = (M + sq I) / tr, so M^-1/2 = (M^1/2)^-1
    r11, r12, r22 = (m11 + sq) / tr, m12 / tr, (m22 + sq) / tr
    rdet = r11 * r22 - r12 * r12
    i11, i12, i22 = r22 / rdet, -r12 / rdet, r11 / rdet
    best = np.zeros_like(m11)
    for ang in np.linspace(0.0, math.pi, n_u, endpoint=False):
        u1, u2 = math.cos(ang), math.sin(ang)
        n11, n12, n21, n22 = -u2, -(u1 + u2), u1, 0.0
        # X = Minv_half @ N @ Minv_half
        t11, t12 = i11 * n11 + i12 * n21, i11 * n12 + i12 * n22
        t21, t22 = i12 * n11 + i22 * n21, i12 * n12 + i22 * n22
        x11, x12 = t11 * i11 + t12 * i12, t11 * i12 + t12 * i22
        x21, x22 = t21 * i11 + t22 * i12, t21 * i12 + t22 * i22
        fro2 = x11 * x11 + x12 * x12 + x21 * x21 + x22 * x22
        dx = x11 * x22 - x12 * x21
        best = np.maximum(best, np.sqrt((fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * dx * dx, 0.0))) / 2.0))
    gap = 2.0 * math.sin(math.pi / (4.0 * n_u))  # farthest unit vector from the grid (spacing pi / n_u)
    return a2 * best / (1.0 - gap)


def pd_terms(model: ELModel, box: np.ndarray, theta_c: np.ndarray, n_q: int = 512) -> PDTerms:
    """The gain-independent sups (cached per model, box and theta_c; ValueError if M is not positive definite)."""
    box = np.asarray(box, dtype=float)
    return _pd_terms_cached(model.name, tuple(box.ravel().tolist()), tuple(np.asarray(theta_c, float).tolist()),
                            n_q, model)


# --- the frozen sampled loop, per mode --------------------------------------------------------------------
Poly = dict[tuple[int, int], float]  # {(power of tau, power of g): coefficient}


def _pmul(p: Poly, q: Poly) -> Poly:
    out: Poly = {}
    for (i, j), a in p.items():
        for (k, m), b in q.items():
            out[(i + k, j + m)] = out.get((i + k, j + m), 0.0) + a * b
    return out


def _padd(*ps: Poly) -> Poly:
    out: Poly = {}
    for p in ps:
        for key, a in p.items():
            out[key] = out.get(key, 0.0) + a
    return out


def _pscale(p: Poly, s: float) -> Poly:
    return {key: s * a for key, a in p.items()}


@functools.lru_cache(maxsize=4096)
def _mode_polys(kd: float, kp: float, eps: float) -> tuple[Poly, ...]:
    """Entries (11, 12, 22) of (A(tau)^T P A(tau) - P) / tau and of P, as polynomials in (tau, g)."""
    one: Poly = {(0, 0): 1.0}
    A = [[{(0, 0): 1.0, (2, 1): -0.5 * kp}, {(1, 0): 1.0, (2, 1): -0.5 * kd}],
         [{(1, 1): -kp}, {(0, 0): 1.0, (1, 1): -kd}]]
    P = [[{(0, 1): kp}, {(0, 0): eps}], [{(0, 0): eps}, one]]
    PA = [[_padd(_pmul(P[i][0], A[0][j]), _pmul(P[i][1], A[1][j])) for j in range(2)] for i in range(2)]
    out = []
    for i, j in ((0, 0), (0, 1), (1, 1)):
        q = _padd(_pmul(A[0][i], PA[0][j]), _pmul(A[1][i], PA[1][j]), _pscale(P[i][j], -1.0))
        assert abs(sum(a for (t, _), a in q.items() if t == 0)) <= 1e-12 * (1.0 + kp + eps)
        out.append({(t - 1, g): a for (t, g), a in q.items() if t > 0})
    return (out[0], out[1], out[2], P[0][0], P[0][1], P[1][1])


def _enclose(p: Poly, t0: np.ndarray, t1: np.ndarray, g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi] of p over boxes [t0, t1] x [g0, g1] (t, g >= 0: every monomial is monotone in each variable)."""
    lo, hi = np.zeros_like(t0 * g0), np.zeros_like(t0 * g0)
    for (i, j), a in p.items():
        small, big = a * t0 ** i * g0 ** j, a * t1 ** i * g1 ** j
        lo, hi = lo + np.minimum(small, big), hi + np.maximum(small, big)
    return lo, hi


@functools.lru_cache(maxsize=4096)
def mode_rate(kd: float, kp: float, eps: float, T: float, gamma_lo: float, gamma_hi: float, sampled: bool = True,
              n_g: int = 32, n_t: int = 8) -> float:
    """Largest c (0 if none) with ``A(tau)^T P A(tau) <= (1 - c tau) P`` for tau in [0, T], g in [gamma_lo, gamma_hi].

    ``sampled=False`` checks the continuous loop only (tau -> 0): an unsound certificate for tests.
    """
    if eps * eps >= kp * gamma_lo:
        return 0.0
    r11, r12, r22, p11, p12, p22 = _mode_polys(kd, kp, eps)
    ge = np.geomspace(gamma_lo, gamma_hi, n_g + 1) if gamma_hi > gamma_lo else np.array([gamma_lo, gamma_lo])
    te = np.linspace(0.0, T, n_t + 1) if sampled else np.array([0.0, 0.0])
    t0, g0 = np.meshgrid(te[:-1], ge[:-1], indexing="ij")
    t1, g1 = np.meshgrid(te[1:], ge[1:], indexing="ij")
    enc = [_enclose(p, t0, t1, g0, g1) for p in (r11, r12, r22, p11, p12, p22)]

    a11, a22, a12 = enc[0][1], enc[2][1], enc[1]

    def ok(c: float) -> bool:
        hi11 = a11 + c * enc[3][1]
        hi22 = a22 + c * enc[5][1]
        m12 = np.maximum(np.abs(a12[0] + c * enc[4][0]), np.abs(a12[1] + c * enc[4][1]))
        # negative definite on every box: both diagonal sups < 0 and det >= |hi11 hi22| - sup R12^2 > 0
        return bool(np.all((hi11 < 0.0) & (hi22 < 0.0) & (hi11 * hi22 > m12 * m12)))

    if not ok(0.0):
        return 0.0
    lo, hi = 0.0, 1.0 / T
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return 0.999 * lo  # a margin for the rounding of the polynomial coefficients


def certify_tube_pd(model: ELModel, box: np.ndarray, theta_c: np.ndarray, gains: TrackingGains,
                    limits: ReferenceLimits, T: float, tau_max: float, substeps: int = 512,
                    drop: tuple[str, ...] = (), mode_grid: tuple[int, int] = (128, 32)) -> TubeCertificate:
    """Certify ``|q - r| <= rho`` and ``|tau| <= tau_demand <= tau_max`` for the PD law (module docstring).

    Parameters
    ----------
    model, box, theta_c
        Plant structure, the (p, 2) parameter box, the parameters of H (the box centre).
    gains
        k_d = gains.k, k_p = gains.k * gains.lam (Xi does not enter: theta_hat stays in the box).
    limits, T, tau_max
        The reference bounds, the control period (s) and the torque limit (2-norm).
    substeps
        Subintervals of q2 for the sin-dependent sups (module docstring, 8).
    drop
        Terms to leave out ("zoh": the hold, i.e. a continuous-time certificate; "disturbance": the
        theta~ part of D): an UNSOUND certificate, for tests that show the brute force catches it.
    mode_grid
        Subdivisions (of g, of tau) of the frozen sampled loop's check (:func:`mode_rate`); finer is
        less conservative (a larger certified decay rate) and slower.

    Returns
    -------
    TubeCertificate
        ``s_max`` is the bound on ``|e'|``, ``sampled_gain = k_d T gamma_hi``, ``terms`` the per-unit-time
        contributions at the fixed point (disturbance: the estimate's error D_k; hold, coriolis, dH,
        metric, zoh_deviation: the parts of Q) and the proof's constants (c, eps, sigma).
    """
    box = np.asarray(box, dtype=float)
    theta_c = np.asarray(theta_c, dtype=float)
    kd, kp, v, a = gains.k, gains.k * gains.lam, limits.v_max, limits.a_max
    try:
        pt = pd_terms(model, box, theta_c, substeps)
    except ValueError as exc:
        return TubeCertificate(False, math.inf, math.inf, math.inf, math.inf, math.inf, (str(exc),))
    bt = pt.bt
    g_lo, g_hi = bt.gamma_lo, bt.gamma_hm
    sampled_gain = kd * T * g_hi
    zoh = 0.0 if "zoh" in drop else 1.0
    dist = 0.0 if "disturbance" in drop else 1.0
    best: TubeCertificate | None = None
    for frac in (0.2, 0.35, 0.5, 0.65):
        eps = frac * math.sqrt(kp * g_lo)
        c = mode_rate(kd, kp, eps, T, g_lo, g_hi, zoh > 0.0, *mode_grid)
        if c <= 0.0:
            continue
        cert = _fixed_point(pt, kd, kp, eps, c, v, a, T, tau_max, zoh, dist, sampled_gain)
        if best is None or (cert.ok, -cert.rho) > (best.ok, -best.rho):
            best = cert
    if best is None:
        return TubeCertificate(False, math.inf, math.inf, math.inf, math.inf, sampled_gain,
                               (f"sampled loop not certified stable (k_d T gamma_hi = {sampled_gain:.3g}): no decay "
                                "rate c > 0 for the frozen one-period map",))
    return best


def _tube_map(pt: PDTerms, kd: float, kp: float, eps: float, c: float, v: float, a: float, T: float, vb: float,
              zoh: float, dist: float) -> tuple[float, dict[str, float], dict[str, float]]:
    """F(Vbar) of the module docstring (6-7): the bound on V implied by the tube's sups at Vbar."""
    bt = pt.bt
    g_lo, g_hi = bt.gamma_lo, bt.gamma_hm
    sig2 = eps * eps / (kp * g_lo)
    b_v = math.sqrt(2.0 * vb / (1.0 - sig2))
    b_a = math.sqrt(2.0 * vb / (kp * (1.0 - sig2)))
    ep, e_max = b_v / math.sqrt(bt.m_lo), b_a / math.sqrt(bt.h_lo)
    dq = v + ep
    u_m = kd * b_v + kp * b_a / math.sqrt(g_lo)
    n_c = bt.a2_hi * bt.n_n
    hu = min(bt.h_hi * (kd * ep + kp * e_max), math.sqrt(bt.h_hi) * (kd * math.sqrt(g_hi) * b_v + kp * b_a))
    tau_d = bt.m_hi * a + n_c * dq * v + bt.g_hi + hu
    tz = zoh * T
    dlt = tz * dq
    if max(pt.kappa_m, pt.kappa_h) * dlt > 30.0:  # far outside any useful tube
        return math.inf, {}, {}
    zeta_m, zeta_h = math.exp(pt.kappa_m * dlt / 2.0), math.exp(pt.kappa_h * dlt / 2.0)
    delta_m, delta_h = math.expm1(pt.kappa_m * dlt), math.expm1(pt.kappa_h * dlt)
    # D = D_k (the estimate's error at the tick, in the frozen loop) + the hold's change over the period
    d_k = dist * (bt.n_mt * a + bt.a2_w * bt.n_n * dq * v + bt.g_w)
    phi = d_k / math.sqrt(bt.m_lo)  # sup |M_k^-1/2 D_k|
    h_0 = pt.l_m * dlt * a + n_c * (dlt * dq * v + tz * a * v + tz * a * dq)
    den = 1.0 - zeta_m * zeta_m * pt.c_n * v * tz
    if den <= 0.0:
        return math.inf, {}, {}
    e_tot = zeta_m * (zeta_m * g_hi * u_m + (d_k + h_0) / math.sqrt(bt.m_lo) + pt.c_n * dq * b_v) / den
    d_fb = zeta_m * pt.c_n * v * tz * e_tot  # sup |M^-1/2 C(q_k, r') (e' - e'_k)|
    h_m = h_0 / math.sqrt(bt.m_lo) + d_fb  # sup |M^-1/2 (D - D_k)|
    h_h = h_0 / math.sqrt(bt.h_lo) + d_fb / math.sqrt(g_lo)  # sup |H^-1/2 (D - D_k)|
    e_acc = zeta_m * (h_m + pt.c_n * dq * b_v) + delta_m * (g_hi * u_m + phi)
    bf = zeta_m * b_v + tz * e_acc
    g1 = g_hi * (kd * b_v + kp * tz * bf) + phi + 2.0 * eps * bf
    g2 = g_hi * (eps * u_m + kp * zeta_m * b_v) + eps * phi
    dev = tz / 2.0 * e_acc * g1 + tz * tz / 6.0 * e_acc * g2 + eps * tz * tz / 3.0 * e_acc * e_acc
    # |z' + eps z| <= sqrt(2V) in z = M^1/2 e (V = 1/2 |z' + eps z|^2 + 1/2 z^T (k_p S - eps^2) z), or split
    terms = {"hold": min(b_v * h_m + eps * b_a * h_h, math.sqrt(2.0 * vb) * h_m),
             "coriolis": eps * pt.c_n * dq * b_v * b_a / math.sqrt(g_lo),
             "dH": 0.5 * kp * pt.kappa_h * dq * b_a * b_a,
             "metric": kp * delta_h * zeta_h * zeta_m * math.sqrt(g_hi) * b_a * b_v
             + eps * delta_m * zeta_m * zeta_m * b_v * b_v,
             "zoh_deviation": dev}
    q = sum(terms.values())

    def beta(tau: float) -> float:  # sup over the modes of |B(tau)|_P, B = (tau^2 / 2, tau)
        return math.sqrt(0.5 * (kp * g_hi * tau ** 4 / 4.0 + eps * tau ** 3 + tau * tau))

    # ticks: sqrt(V_k+1) <= rho sqrt(V_k) + beta(T) phi (+ T Q): the fixed point s of s^2 = (rho s + bp)^2 + T Q
    rho2, bp = 1.0 - c * T, beta(T) * phi
    if not 0.0 < c * T < 1.0:
        return math.inf, terms, {}
    r1 = math.sqrt(rho2)
    s_t = (r1 * bp + math.sqrt(r1 * r1 * bp * bp + (1.0 - rho2) * (bp * bp + T * q))) / (1.0 - rho2)
    v_tick = s_t * s_t
    taus = np.linspace(0.0, T, 17)  # between ticks, monotone pieces on a grid
    v_int = max((math.sqrt(1.0 - c * t0) * s_t + beta(t1) * phi) ** 2 + t1 * q for t0, t1 in zip(taus[:-1], taus[1:]))
    terms["disturbance"] = 2.0 * s_t * bp / T + bp * bp / T  # per unit time, at the tick fixed point
    sups = {"rho": e_max, "s_max": ep, "dq_max": dq, "tau_demand": tau_d,
            "D_max": d_k + h_0 + math.sqrt(bt.m_hi) * d_fb}
    return max(v_tick, v_int), terms, sups


def _fixed_point(pt: PDTerms, kd: float, kp: float, eps: float, c: float, v: float, a: float, T: float,
                 tau_max: float, zoh: float, dist: float, sampled_gain: float) -> TubeCertificate:
    """The smallest certified Vbar with F(Vbar) < Vbar (module docstring, 7), as a certificate."""

    def f(vb: float) -> float:
        return _tube_map(pt, kd, kp, eps, c, v, a, T, vb, zoh, dist)[0]

    start = None
    for vb in np.geomspace(1e-12, 1e6, 19):
        if f(float(vb)) < vb:
            start = float(vb)
            break
    if start is None:
        return TubeCertificate(False, math.inf, math.inf, math.inf, math.inf, sampled_gain,
                               ("tube fixed point does not converge (the perturbations outgrow the decay rate "
                                f"c = {c:.3g} of the sampled loop)",))
    vbar = start
    for _ in range(400):  # F is monotone: from a point with F(V) < V the iterates decrease to the fixed point
        nv = f(vbar)
        if nv >= vbar * (1.0 - 1e-9):
            break
        vbar = nv
    vbar = max(vbar * (1.0 + 1e-6), 1e-300)
    step = 1e-3
    while not f(vbar) < vbar:  # rounding at the fixed point: step up towards the known-good start
        vbar, step = min(vbar * (1.0 + step), start), 2.0 * step
    _, terms, sups = _tube_map(pt, kd, kp, eps, c, v, a, T, vbar, zoh, dist)
    reasons = []
    if sups["tau_demand"] > tau_max:
        reasons.append(f"torque demand {sups['tau_demand']:.4g} > tau_max {tau_max:.4g}")
    extra = {"c": c, "eps": eps, "sigma": eps / math.sqrt(kp * pt.bt.gamma_lo), "D_max": sups["D_max"]}
    return TubeCertificate(not reasons, sups["rho"], sups["s_max"], sups["dq_max"], sups["tau_demand"], sampled_gain,
                           tuple(reasons), tuple(sorted({**terms, **extra}.items())))


def choose_gains_pd(model: ELModel, box: np.ndarray, T: float, limits: ReferenceLimits, tau_max: float,
                    theta_c: np.ndarray | None = None, Xi: float = 0.05) -> TrackingGains:
    """The (k_d, lam = k_p / k_d) of smallest certified rho on a grid (k_d T gamma_hi up to 1.4).

    Without any certified pair it returns the pair of smallest finite rho, else a mid-grid pair (its
    certificate then says why it fails).
    """
    box = np.asarray(box, dtype=float)
    tc = box.mean(axis=1) if theta_c is None else np.asarray(theta_c, dtype=float)
    bt = pd_terms(model, box, tc).bt
    k_unit = 1.0 / (T * bt.gamma_hm)
    best: tuple[bool, float, TrackingGains] | None = None
    for fk in (0.2, 0.35, 0.5, 0.7, 0.9, 1.1, 1.4):
        kd = fk * k_unit
        for fl in (0.12, 0.25, 0.5, 1.0, 2.0):  # k_p = k_d lam ~ (k_d gamma_lo)^2 fl: the slow mode's damping
            lam = fl * kd * bt.gamma_lo
            g = TrackingGains(k=kd, lam=lam, Xi=Xi)
            c = certify_tube_pd(model, box, tc, g, limits, T, tau_max, mode_grid=(64, 16))
            if math.isfinite(c.rho) and (best is None or (c.ok, -c.rho) > (best[0], -best[1])):
                best = (c.ok, c.rho, g)
    if best is None:
        return TrackingGains(k=0.5 * k_unit, lam=0.3 * 0.5 * k_unit * bt.gamma_lo, Xi=Xi)
    return best[2]
