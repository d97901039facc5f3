"""Safety functions s_k and the two barrier conditions built on them.

Safety functions (Section V)::

    obstacle k:    s = |q - p_k(t)|^2 - r_k^2                       (36)
    constraint k:  s = b_k - a_k . q

Both have relative degree two: ``s'' = alpha + beta . ddq`` with

    obstacle:   alpha = 2 |dq - v_k|^2 - 2 (q - p_k) . a_k,  beta = 2 (q - p_k)
    constraint: alpha = 0,                                   beta = -a_k

where ``v_k, a_k`` are the obstacle's exact velocity and acceleration (the
dB/dt terms of moving obstacles).  With the nominal model
``ddq = Mbar^{-1} (tau - hbar)`` every condition is written in one form::

    psi' = f + c . Mbar^{-1} tau + Delta   and required   psi' <= u,

``Delta`` being the model error in psi' (52).  Two families:

``paper``   psi = B = -ln(s/(1+s)) + xi atan(delta s'^2)          (39), u = iota / B  (40)
``ecbf``    psi = -h',  u = alpha1 h' + alpha0 h, i.e. h'' + alpha1 h' + alpha0 h >= 0,
            the exponential CBF of refs. [67], [68] on the signed clearance h
            (:func:`distance_terms`), whose zero set is the same as s = 0.

Outside the ECBF's inner set
----------------------------
The ECBF keeps h > 0 only from states with h' + p h >= 0, p the larger root of
x^2 - alpha1 x + alpha0 (the condition factors as (d/dt + p')(h' + p h) >= 0).  A state
outside it -- the world's brake ``-K dq`` turned a follower's velocity towards a barrier,
a restarted follower, a late command -- is only driven back to that set at the rate p',
and h crosses zero on the way: with paper.toml's alpha (2, 1), a follower 0.085 from ob1
moving in at 0.116 after one braked period reaches h = 0 after 2.7 s on the least the rows
allow (seen in a realtime run on an overloaded machine, with more brakes on the way: three
followers inside ob1, every QP feasible).  There
:func:`ecbf_bound` asks for the kinematic bound instead::

    h'' >= h'^2 / h      (h > 0, h' < -p h),   i.e.  u = -h'^2 / h,

under which h'/h cannot decrease: h >= h(0) exp(-|h'(0)| t / h(0)) > 0, the approach
speed falling with the clearance (the peak deceleration h'(0)^2 / h(0) is asked at once:
twice what stopping exactly at the barrier takes).  On the boundary h' = -p h the two
bounds on h'' are equal (p^2 h, p being a root) and beyond it the kinematic one is the
larger ((h'/h)^2 - alpha1 (h'/h) ... = (|h'|/h - p)(|h'|/h - p') > 0), so the rows change
only outside the set, and continuously.  ``docs/safety.md`` ("Outside the
inner set") has the run and the test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wire.scenario import Scenario

__all__ = [
    "geometry_of", "ecbf_switch_rate", "ecbf_bound",
    "Geometry", "safety_terms", "distance_terms", "BarrierTerms", "barrier_terms", "PlanarECBF", "robust_term", "S_FLOOR",
]

#: s is floored here before the log barrier is evaluated (it is undefined for s <= 0)
S_FLOOR = 1e-12


def ecbf_switch_rate(alpha1: float, alpha0: float) -> float:
    """p: the ECBF's inner set is h' + p h >= 0 (the larger root of x^2 - alpha1 x + alpha0; its real
    part alpha1 / 2 when the roots are complex, where the ECBF has no such set and the bounds meet
    nowhere: the kinematic bound then takes over beyond h' = -alpha1 h / 2)."""
    disc = alpha1 * alpha1 - 4.0 * alpha0
    return 0.5 * (alpha1 + math.sqrt(disc)) if disc >= 0.0 else 0.5 * alpha1


def ecbf_bound(hd: np.ndarray, h: np.ndarray, alpha1: float, alpha0: float) -> np.ndarray:
    """u of the ECBF rows (``-h'' <= u``): ``alpha1 h' + alpha0 h`` in the inner set, ``-h'^2 / h``
    outside it (module docstring, "Outside the ECBF's inner set")."""
    u = alpha1 * hd + alpha0 * h
    out = (h > 0.0) & (hd < -ecbf_switch_rate(alpha1, alpha0) * h)
    if out.any():
        u = np.where(out, -(hd * hd) / np.where(out, h, 1.0), u)
    return u


@dataclass(frozen=True)
class Geometry:
    """Static part of the safe set: obstacle radii and half-planes a . q <= b."""

    radii: np.ndarray  # (no,)
    con_a: np.ndarray  # (nc, d)
    con_b: np.ndarray  # (nc,)

    @property
    def n_obstacles(self) -> int:
        return int(self.radii.shape[0])

    @property
    def n_barriers(self) -> int:
        return int(self.radii.shape[0] + self.con_b.shape[0])


def safety_terms(
    q: np.ndarray,
    dq: np.ndarray,
    obs_p: np.ndarray,
    obs_v: np.ndarray,
    obs_a: np.ndarray,
    geom: Geometry,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(s, s', alpha, beta) of every barrier, obstacles first, then constraints.

    ``s'' = alpha + beta @ ddq``; shapes (nb,), (nb,), (nb,), (nb, d).
    """
    no = geom.radii.shape[0]
    p = q - obs_p
    w = dq - obs_v
    # one stacked product gives |p|^2, p.w, |w|^2, p.a per obstacle (fewer numpy calls)
    pw = np.concatenate([p, p, w, p], axis=0) * np.concatenate([p, w, w, obs_a], axis=0)
    sums = pw.sum(axis=1)
    s = np.empty(geom.n_barriers)
    sd = np.empty(geom.n_barriers)
    alpha = np.zeros(geom.n_barriers)
    s[:no] = sums[:no] - geom.radii**2
    sd[:no] = 2.0 * sums[no : 2 * no]
    alpha[:no] = 2.0 * sums[2 * no : 3 * no] - 2.0 * sums[3 * no :]
    s[no:] = geom.con_b - geom.con_a @ q
    sd[no:] = -(geom.con_a @ dq)
    beta = np.concatenate([2.0 * p, -geom.con_a])
    return s, sd, alpha, beta


def distance_terms(
    q: np.ndarray,
    dq: np.ndarray,
    obs_p: np.ndarray,
    obs_v: np.ndarray,
    obs_a: np.ndarray,
    geom: Geometry,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(h, h', alpha, beta) of the signed clearances, with ``h'' = alpha + beta @ ddq``.

    ``h = |q - p| - r`` for obstacles and ``(b - a.q)/|a|`` for half-planes: the same
    safe sets as s > 0, but with derivatives of order one at any distance (s grows
    like the squared distance, so its rows and model errors for far obstacles are
    hundreds of times larger than for near ones).  With n = (q - p)/|q - p|, w = dq - v::

        h'  = n.w,   h'' = (|w|^2 - (n.w)^2)/|q - p| - n.a + n.ddq
    """
    no = geom.radii.shape[0]
    p = q - obs_p
    w = dq - obs_v
    dist = np.sqrt((p * p).sum(axis=1))
    n = p / dist[:, None]
    nw = (n * w).sum(axis=1)
    ww = (w * w).sum(axis=1)
    na = (n * obs_a).sum(axis=1)
    norms = np.sqrt((geom.con_a * geom.con_a).sum(axis=1))
    a_unit = geom.con_a / norms[:, None]
    nbar = geom.n_barriers
    h = np.empty(nbar)
    hd = np.empty(nbar)
    alpha = np.zeros(nbar)
    h[:no] = dist - geom.radii
    hd[:no] = nw
    alpha[:no] = (ww - nw * nw) / dist - na
    h[no:] = (geom.con_b - geom.con_a @ q) / norms
    hd[no:] = -(a_unit @ dq)
    beta = np.concatenate([n, -a_unit])
    return h, hd, alpha, beta


@dataclass
class BarrierTerms:
    """One step's barrier data: psi' = f + g . tau + Delta, required psi' <= u."""

    s: np.ndarray
    sd: np.ndarray
    psi: np.ndarray
    f: np.ndarray
    c: np.ndarray  # (nb, d): g = c @ Mbar^{-1}
    g: np.ndarray  # (nb, d)
    u: np.ndarray


def barrier_terms(
    kind: str,
    s: np.ndarray,
    sd: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    minv: np.ndarray,
    h: np.ndarray,
    xi: float,
    delta: float,
    iota: float,
    alpha1: float,
    alpha0: float,
    recover: bool = False,
) -> BarrierTerms:
    """Barrier quantities for the nominal model (Mbar^{-1} = ``minv``, hbar = ``h``); ``recover``: the ECBF
    rows take the kinematic bound outside the inner set (module docstring)."""
    drift = alpha - beta @ (minv @ h)  # s'' at tau = 0 under the nominal model
    if kind == "ecbf":
        psi = -sd
        f = -drift
        c = -beta
        u = ecbf_bound(sd, s, alpha1, alpha0) if recover else alpha1 * sd + alpha0 * s
    elif kind == "paper":
        sp = np.maximum(s, S_FLOOR)
        B = -np.log(sp / (1.0 + sp)) + xi * np.arctan(delta * sd * sd)
        B_s = -1.0 / (sp * (1.0 + sp))
        B_sd = 2.0 * xi * delta * sd / (1.0 + delta * delta * sd**4)
        psi = B
        f = B_s * sd + B_sd * drift
        c = B_sd[:, None] * beta
        u = iota / B
    else:
        raise ValueError(f"unknown barrier {kind!r}")
    g = c @ minv
    return BarrierTerms(s=s, sd=sd, psi=psi, f=f, c=c, g=g, u=u)


class PlanarECBF:
    """The ECBF rows for d = 2 in one fused scalar pass (the control loop's hot path).

    Computes exactly what ``distance_terms`` followed by ``barrier_terms("ecbf", ...)``
    compute, plus the paper's s_k (s = h (h + 2r) for obstacles, s = h |a| for
    half-planes), but barrier by barrier in Python floats.  For 8 barriers of two
    components each, numpy's per-call overhead (about 25 calls on 2-vectors) costs
    several times the arithmetic; one pass of float arithmetic and a single array
    construction at the end is about 7x faster.  ``tests/test_barriers.py`` checks it
    against the vectorised reference on random states.
    """

    def __init__(self, geom: Geometry) -> None:
        if geom.con_a.size and geom.con_a.shape[1] != 2:
            raise ValueError("PlanarECBF needs d = 2")
        self.n_obstacles = geom.n_obstacles
        self.n_barriers = geom.n_barriers
        self.radii = [float(r) for r in geom.radii]
        norms = np.sqrt((geom.con_a * geom.con_a).sum(axis=1)) if geom.con_b.size else np.zeros(0)
        # unit normals and offsets: h = (b - a.q)/|a| = b_u - a_u . q
        self.cons = [
            (float(a[0] / n), float(a[1] / n), float(b / n), float(n)) for a, b, n in zip(geom.con_a, geom.con_b, norms)
        ]

    def terms(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        obs_p: np.ndarray,
        obs_v: np.ndarray,
        obs_a: np.ndarray,
        minv: np.ndarray,
        h: np.ndarray,
        alpha1: float,
        alpha0: float,
        recover: bool = False,
    ) -> tuple[np.ndarray, BarrierTerms]:
        """(paper s_k, ECBF terms on the clearances); same meaning as the reference pair."""
        q1, q2 = q.tolist()
        d1, d2 = dq.tolist()
        (m11, m12), (m21, m22) = minv.tolist()
        h1, h2 = h.tolist()
        acc1 = m11 * h1 + m12 * h2  # Mbar^{-1} hbar: the drift acceleration at tau = 0
        acc2 = m21 * h1 + m22 * h2
        p = ecbf_switch_rate(alpha1, alpha0) if recover else math.inf
        out: list[float] = []
        for (px, py), (vx, vy), (ax, ay), r in zip(obs_p.tolist(), obs_v.tolist(), obs_a.tolist(), self.radii):
            ex, ey = q1 - px, q2 - py
            wx, wy = d1 - vx, d2 - vy
            dist = math.sqrt(ex * ex + ey * ey)
            # at the centre the normal is undefined: NaN rows, as distance_terms (the QP drops them)
            dn = dist if dist > 0.0 else math.nan
            nx, ny = ex / dn, ey / dn
            nw = nx * wx + ny * wy
            alpha = (wx * wx + wy * wy - nw * nw) / dn - (nx * ax + ny * ay)
            hv = dist - r
            u = -nw * nw / hv if hv > 0.0 and nw < -p * hv else alpha1 * nw + alpha0 * hv  # ecbf_bound
            # psi = -h', f = -(alpha - n . Mbar^{-1} hbar), c = -n, g = c Mbar^{-1}
            out += (hv, nw, -nw, nx * acc1 + ny * acc2 - alpha, -nx, -ny,
                    -(nx * m11 + ny * m21), -(nx * m12 + ny * m22), u, hv * (hv + 2.0 * r))
        for ux, uy, bu, norm in self.cons:
            hv = bu - ux * q1 - uy * q2
            hd = -(ux * d1 + uy * d2)
            u = -hd * hd / hv if hv > 0.0 and hd < -p * hv else alpha1 * hd + alpha0 * hv  # ecbf_bound
            # beta = -a_u, alpha = 0: f = -(0 + a_u . Mbar^{-1} hbar), c = a_u
            out += (hv, hd, -hd, -(ux * acc1 + uy * acc2), ux, uy,
                    ux * m11 + uy * m21, ux * m12 + uy * m22, u, hv * norm)
        a = np.array(out).reshape(self.n_barriers, 10)
        bt = BarrierTerms(s=a[:, 0], sd=a[:, 1], psi=a[:, 2], f=a[:, 3], c=a[:, 4:6], g=a[:, 6:8], u=a[:, 8])
        return a[:, 9], bt


def robust_term(t: float, eps0: float, l_delta: float, k1: float) -> float:
    """N(t) = eps0 e^{-k1 t} + l / k1, the quantified bound of Lemma 3 (54)-(55)."""
    return eps0 * math.exp(-k1 * t) + l_delta / k1


def geometry_of(sc: Scenario) -> Geometry:
    """The safe sets of a scenario: obstacle radii and the half-planes a.q <= b."""
    d = sc.dof
    return Geometry(
        radii=np.array([ob.radius for ob in sc.obstacle], dtype=float),
        con_a=np.array([c.a for c in sc.constraint], dtype=float).reshape(-1, d),
        con_b=np.array([c.b for c in sc.constraint], dtype=float),
    )
