"""The OB-CBF filter's common step for d = 2 in one scalar pass: certify the nominal torque.

In most steps no barrier row binds: the clipped nominal torque keeps every derived row
with the vertex spare (agent.safety.obcbf, "fast path") and the QP is not called.  The
reference path computes that answer with about 40 numpy calls on arrays of 2 and 8
entries (the barrier terms, the observer's estimate, the end-of-period bound, the
excess, the observer's update), each costing more in call overhead than its
arithmetic.  :func:`certify_nominal` computes the same quantities, row by row, in
Python floats, in the same order of operations, and commits the observer's update
only when the nominal torque is certified; otherwise it changes nothing and returns
None, and the caller runs the reference path (the QP).  The only difference from the
reference is the rounding of the two-term dot products ``g . tau`` (numpy may fuse
them), below 1e-15 relative; ``tests/unit/agent/test_obcbf_fast.py`` compares the two
(Hypothesis, 1e-12) and the whole filter over a run.

It applies when the reference path would take the plain derived rows: the fixed J
(no speed table), the observer started, a finite nominal torque.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agent.safety.filter_base import FilterOutput
from plant.barriers import ecbf_switch_rate

#: the filter these functions read (an agent.safety.obcbf.ObCbfFilter: obcbf imports this module,
#: so the type is not imported back, which would close an import cycle)
ObCbfFilter = Any

__all__ = ["fast_path_applies", "certify_nominal"]


def fast_path_applies(f: ObCbfFilter) -> bool:
    """Whether the filter's configuration can take :func:`certify_nominal` at all (fixed per run)."""
    return f.derived is not None and f.rows.planar is not None and f.N_tab is None and f.nb > 0


def certify_nominal(f: ObCbfFilter, q: np.ndarray, dq: np.ndarray, tau_bar: np.ndarray, ob_p: np.ndarray,
                    ob_v: np.ndarray, ob_a: np.ndarray, tau_prev: np.ndarray) -> FilterOutput | None:
    """The filter's output when the clipped nominal torque is certified, else None (nothing changed).

    Same meaning as ``ObCbfFilter._solve_derived``: the derived row bounds ``min(u, u_T) - N``,
    the observer's estimate, the vertex spare ``W |tau_c - tau_prev|_inf``; on success the
    observer's update and the diagnostics margin, as the reference path does them.
    """
    obs = f.observer
    if not obs.started:
        return None
    t1, t2 = tau_bar.tolist()
    lo1, lo2 = f.lo_f
    hi1, hi2 = f.hi_f
    # clip as np.minimum(np.maximum(tau_bar, lo), hi); a NaN torque goes to the reference path
    if not (math.isfinite(t1) and math.isfinite(t2)):
        return None
    tc1 = min(max(t1, lo1), hi1)
    tc2 = min(max(t2, lo2), hi2)
    p1, p2 = tau_prev.tolist()
    e1, e2 = abs(tc1 - p1), abs(tc2 - p2)
    spare = f.W * (e1 if e1 >= e2 else e2)
    minv, hbar = f.model.minv_h(q, dq, f.theta_nom)
    q1, q2 = q.tolist()
    d1, d2 = dq.tolist()
    (m11, m12), (m21, m22) = minv.tolist()
    h1, h2 = hbar.tolist()
    acc1 = m11 * h1 + m12 * h2  # Mbar^{-1} hbar, as PlanarECBF
    acc2 = m21 * h1 + m22 * h2
    a1, a0 = f.rows.bp.alpha1, f.rows.bp.alpha0
    p_in = ecbf_switch_rate(a1, a0) if f.rows.bp.recover else math.inf
    k1 = obs.k1
    kd, kh = f._kd, f._kh
    kJ, N = f._kJ_f, f._N_f
    eta = obs.eta.tolist()
    dtk1 = f.dt * k1
    new_eta: list[float] = []
    s_out: list[float] = []
    margin: list[float] = []
    worst = -math.inf
    k = 0
    for (px, py), (vx, vy), (ax, ay), r in zip(ob_p.tolist(), ob_v.tolist(), ob_a.tolist(), f.rows.planar.radii):
        ex, ey = q1 - px, q2 - py
        wx, wy = d1 - vx, d2 - vy
        dist = math.sqrt(ex * ex + ey * ey)
        if not dist > 0.0:
            return None  # NaN rows: the reference path (and the QP) handle them
        nx, ny = ex / dist, ey / dist
        nw = nx * wx + ny * wy
        alpha = (wx * wx + wy * wy - nw * nw) / dist - (nx * ax + ny * ay)
        hv = dist - r
        fk = nx * acc1 + ny * acc2 - alpha
        g1, g2 = -(nx * m11 + ny * m21), -(nx * m12 + ny * m22)
        u = -nw * nw / hv if hv > 0.0 and nw < -p_in * hv else a1 * nw + a0 * hv  # barriers.ecbf_bound
        dh = k1 * -nw - eta[k]  # psi = -h'
        uT = kd * nw + kh * hv - kJ[k]
        bound = (u if u <= uT else uT) - N[k]
        gt = g1 * tc1 + g2 * tc2
        excess = gt - (bound - fk - dh)
        if not excess <= worst:
            if excess != excess:
                return None  # NaN: the reference's max is NaN and it goes to the QP
            worst = excess
        new_eta.append(eta[k] + dtk1 * (fk + gt + dh))
        s_out.append(hv * (hv + 2.0 * r))
        margin.append(u - bound)
        k += 1
    for ux, uy, bu, norm in f.rows.planar.cons:
        hv = bu - ux * q1 - uy * q2
        hd = -(ux * d1 + uy * d2)
        fk = -(ux * acc1 + uy * acc2)
        g1, g2 = ux * m11 + uy * m21, ux * m12 + uy * m22
        u = -hd * hd / hv if hv > 0.0 and hd < -p_in * hv else a1 * hd + a0 * hv
        dh = k1 * -hd - eta[k]
        uT = kd * hd + kh * hv - kJ[k]
        bound = (u if u <= uT else uT) - N[k]
        gt = g1 * tc1 + g2 * tc2
        excess = gt - (bound - fk - dh)
        if not excess <= worst:
            if excess != excess:
                return None
            worst = excess
        new_eta.append(eta[k] + dtk1 * (fk + gt + dh))
        s_out.append(hv * norm)
        margin.append(u - bound)
        k += 1
    if not worst + spare <= 0.0:
        return None
    tau_c = np.array([tc1, tc2])
    obs.eta = np.array(new_eta)
    f.last_margin = np.array(margin)
    return FilterOutput(tau_c, "nominal", 0, np.array(s_out))
