"""Set-membership identification: shrink the known parameter box with every measured period.

The derived rows are robust over a grid of models of the box (agent.safety.obcbf.vertex_rows).
On a wide box (true parameters on its edge, near-singular corners) that robustness leaves
almost no certified authority: a torque that moves the follower away from one barrier
under one model moves it toward another barrier under another, the hard QP is infeasible
and the slack QP's least-violation torque is about 0 -- the follower coasts into the wall
(campaign gen-0043) or is overrun in a pocket (gen-0035, gen-0046); docs/safety.md,
"Set-membership".  But every period measures the plant: an Euler-Lagrange model is linear
in its parameters, ``M(q) ddq + C(q, dq) dq + G(q) = Y(q, dq, ddq, dq) theta = tau``, and
with the mean acceleration over the period ``a = (dq_{k+1} - dq_k) / T`` under the held
torque

    |Y(q_k, dq_k, a, dq_k) theta - tau_k| = |M(q_k) (a - ddq(t_k))| <= |M| T / 2 sup |dddq|,

so the true theta lies in the slab ``|y_j . theta - tau_j| <= eps`` of each joint j.
:func:`shrink_box` intersects the box with the slabs (interval propagation: sound, the
result contains every theta of the old box that lies in the slabs), so the box only
shrinks and always contains the true parameters -- provided the torque the plant held is
the one the controller computed (see the module docs in docs/safety.md for the hold).

``eps`` (:func:`residual_bound`) follows from sups over the original box (grid sups like
agent.safety.margins.model_bounds): the speed over the period from the smallest fixed point of
``v = |dq_k| + T A(v)`` with ``A(v) = minv_max (|tau| + C2 v^2 + G0)`` (the sup of the
acceleration), then

    |dddq| <= Dm v (|tau| + C2 v^2 + G0) + minv_max (Hq v^3 + 2 C2 v A + Gq v)

with ``Dm`` the configuration rate of ``M^{-1}``, ``Hq`` that of the velocity-quadratic
part of ``h``, ``Gq`` that of ``G`` (per unit speed).  Pure, numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.models import ELModel
from plant.params import box_grid
from plant.sv2 import singular_values

__all__ = ["MembershipBounds", "membership_bounds", "residual_bound", "shrink_box", "SetMembership"]

_Q_GRID = 73
_PARAM_POINTS = 5
_DIRS = 36
_FD = 1e-6


@dataclass(frozen=True)
class MembershipBounds:
    """Sups over the original box and every configuration (per unit speed where marked)."""

    M_max: float  # sup ||M||_2
    minv_max: float  # sup ||M^{-1}||_2
    C2: float  # sup |C(q, u) u| over |u| = 1
    G0: float  # sup |G|
    Dm: float  # sup ||d M^{-1}/dq . u||_2 over |u| = 1
    Hq: float  # sup |d/dq (C(q, u) u) . u| over |u| = 1
    Gq: float  # sup |dG/dq . u| over |u| = 1


_CACHE: dict[tuple[str, bytes], "MembershipBounds"] = {}


def membership_bounds(model: ELModel, box: np.ndarray) -> MembershipBounds:
    """Cached :func:`_membership_bounds` (every follower of a scenario shares the known box)."""
    key = (model.name, np.asarray(box, float).tobytes())
    if key not in _CACHE:
        _CACHE[key] = _membership_bounds(model, box)
    return _CACHE[key]


def _membership_bounds(model: ELModel, box: np.ndarray) -> MembershipBounds:
    """Grid sups of :class:`MembershipBounds` over ``box`` (p, 2), central differences in q.

    Only q2 matters for planar2 (M, C depend on q2) and nothing for the point mass.  The
    velocity-quadratic part is a quadratic form in u, ``h_C(u) = u1^2 H11 + 2 u1 u2 H12 + u2^2 H22``,
    and the q-derivatives are linear in the direction, so three evaluations per configuration
    give every direction u of the unit circle exactly.
    """
    grid = box_grid(np.asarray(box, float), _PARAM_POINTS)
    ang = np.linspace(0.0, 2.0 * np.pi, _DIRS, endpoint=False)
    u1, u2 = np.cos(ang), np.sin(ang)
    qs = np.linspace(0.0, 2.0 * np.pi, _Q_GRID, endpoint=False) if model.name == "planar2" else np.zeros(1)
    M_max = minv_max = C2 = G0 = Dm = Hq = Gq = 0.0
    zero = np.zeros(2)
    e1, e2, e12 = np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0])

    def quad(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(minv, G, h_C over the directions (G, K, 2)) at q."""
        minv, g = model.minv_h_many(q, zero, grid)
        h11 = model.minv_h_many(q, e1, grid)[1] - g
        h22 = model.minv_h_many(q, e2, grid)[1] - g
        h12 = 0.5 * (model.minv_h_many(q, e12, grid)[1] - g - h11 - h22)
        hc = (u1[None, :, None] ** 2 * h11[:, None] + 2 * (u1 * u2)[None, :, None] * h12[:, None]
              + u2[None, :, None] ** 2 * h22[:, None])
        return minv, g, hc

    for q2 in qs:
        q = np.array([0.0, q2])
        minv, g, hc = quad(q)
        sv = singular_values(minv)
        minv_max = max(minv_max, float(sv.max()))
        M_max = max(M_max, float(1.0 / sv.min()))
        G0 = max(G0, float(np.linalg.norm(g, axis=1).max()))
        C2 = max(C2, float(np.linalg.norm(hc, axis=2).max()))
        dmi, dg, dhc = [], [], []
        for e in (e1, e2):
            mp, gp, hp = quad(q + _FD * e)
            mm, gm, hm = quad(q - _FD * e)
            dmi.append((mp - mm) / (2 * _FD))
            dg.append((gp - gm) / (2 * _FD))
            dhc.append((hp - hm) / (2 * _FD))
        # along u: d/dq . u = u1 d/dq1 + u2 d/dq2
        Dmu = u1[:, None, None, None] * dmi[0][None] + u2[:, None, None, None] * dmi[1][None]  # (K, G, 2, 2)
        Dm = max(Dm, float(singular_values(Dmu.reshape(-1, 2, 2)).max()))
        Gu = u1[:, None, None] * dg[0][None] + u2[:, None, None] * dg[1][None]
        Gq = max(Gq, float(np.linalg.norm(Gu, axis=2).max()))
        Hu = u1[None, :, None] * dhc[0] + u2[None, :, None] * dhc[1]  # (G, K, 2): d/dq h_C(u) . u
        Hq = max(Hq, float(np.linalg.norm(Hu, axis=2).max()))
    return MembershipBounds(M_max=M_max, minv_max=minv_max, C2=C2, G0=G0, Dm=Dm, Hq=Hq, Gq=Gq)


def residual_bound(mb: MembershipBounds, T: float, speed0: float, tau_norm: float, accel_mean: float,
                   iters: int = 8) -> float:
    """eps: the bound on |M(q_k) (a - ddq(t_k))| over one period (module docstring); inf if none.

    A priori (continuity in time): the period's speed is at most the smallest fixed point
    ``v_cap`` of ``v = speed0 + T A(v)``, ``A(v) = minv_max (|tau| + C2 v^2 + G0)``, reached by
    iterating upward from speed0; without one (a torque that the box's most mobile model could
    turn into a large speed within the period) there is no bound and the measurement is not used.
    Then the measured mean acceleration ``accel_mean`` tightens it: with ``A`` the period's sup
    of |ddq|, ``v`` of |dq| and ``J`` of |dddq|,

        v <= speed0 + T A,   A <= accel_mean + T J,
        J <= Dm v M_max A + minv_max (Hq v^3 + 2 C2 v A + Gq v)

    (``d(M^{-1})/dt (tau - h) = d(M^{-1})/dt M ddq``).  The right-hand sides are increasing, so
    iterating them from an upper bound (the a-priori caps) gives upper bounds at every step.
    """
    # the smallest fixed point of v = speed0 + T A(v) (continuity in time: the period's speed starts
    # below it and cannot cross the band above it where v > speed0 + T A(v)); none: no bound.
    # v = b + c v^2 with b = speed0 + T minv_max (|tau| + G0), c = T minv_max C2: the smaller root,
    # 2 b / (1 + sqrt(1 - 4 b c)), in closed form (an iteration from speed0 converges to it at the
    # rate 2 c v, too slowly near 4 b c = 1 to stop at a bound in a fixed number of steps)
    # (the bounds as locals and the jerk inline: this runs every step of every follower; the same
    # operations in the same order as the formulas above)
    minv_max, C2, G0, M_max = mb.minv_max, mb.C2, mb.G0, mb.M_max
    Dm, Hq, Gq = mb.Dm, mb.Hq, mb.Gq
    C2x2 = 2.0 * C2  # the first product of 2 C2 v A, evaluated left to right
    b = speed0 + T * minv_max * (tau_norm + G0)
    c = T * minv_max * C2
    disc = 1.0 - 4.0 * b * c
    if not (math.isfinite(b) and disc >= 0.0):
        return math.inf
    v_cap = 2.0 * b / (1.0 + math.sqrt(disc)) * (1.0 + 1e-12)  # rounded up: an upper bound of the root
    if not v_cap < 1e6:
        return math.inf
    v = v_cap
    A_cap = minv_max * (tau_norm + C2 * v_cap * v_cap + G0)
    A = A_cap
    # J = jerk(v, A) = Dm v M_max A + minv_max (Hq v^3 + 2 C2 v A + Gq v), iterated from the caps
    for _ in range(iters):
        v = min(v_cap, speed0 + T * A)
        J = Dm * v * M_max * A + minv_max * (Hq * v ** 3 + C2x2 * v * A + Gq * v)
        A = min(A_cap, accel_mean + T * J)
    J = Dm * v * M_max * A + minv_max * (Hq * v ** 3 + C2x2 * v * A + Gq * v)
    # rounding: a = (dq_{k+1} - dq_k) / T carries ~1e-16 |dq| / T (the point mass has J = 0)
    fp = 1e-12 * (M_max * (speed0 + v) / T + tau_norm + 1.0)
    return M_max * 0.5 * T * J + fp


def shrink_box(box: np.ndarray, Y: np.ndarray, tau: np.ndarray, eps: float) -> np.ndarray:
    """The box intersected with the slabs |Y_j . theta - tau_j| <= eps (interval propagation).

    For each joint j and parameter i: y_ji theta_i lies in tau_j +- eps minus the range of the
    other terms over the box, so theta_i's interval is cut to that; sound (no theta of the box
    inside the slabs is lost).  Returns a new (p, 2) array; lo > hi on some axis means the box
    and the slabs do not meet (the measurement contradicts the box).
    """
    box = np.asarray(box, dtype=float)
    lo_b, hi_b = box[:, 0].tolist(), box[:, 1].tolist()
    _shrink(lo_b, hi_b, np.asarray(Y, dtype=float).tolist(), np.asarray(tau, dtype=float).tolist(), float(eps))
    return np.array([lo_b, hi_b]).T


def _shrink(lo_b: list[float], hi_b: list[float], Y: list[list[float]], tau: list[float], eps: float) -> bool:
    """:func:`shrink_box` in place on the bounds, in Python floats (p is 3: numpy calls would cost more
    than the arithmetic); False when the box and a slab do not meet (the bounds are then left crossed)."""
    p = len(lo_b)
    rng = range(p)
    for y, tj in zip(Y, tau):
        lo_t = [min(y[i] * lo_b[i], y[i] * hi_b[i]) for i in rng]  # the range of y_i theta_i over the box
        hi_t = [max(y[i] * lo_b[i], y[i] * hi_b[i]) for i in rng]
        for i in rng:
            yi = y[i]
            if abs(yi) < 1e-12:
                continue
            r_lo = sum(lo_t) - lo_t[i]
            r_hi = sum(hi_t) - hi_t[i]
            x1 = (tj - eps - r_hi) / yi
            x2 = (tj + eps - r_lo) / yi
            if x1 > x2:
                x1, x2 = x2, x1
            if x1 > lo_b[i]:
                lo_b[i] = x1
            if x2 < hi_b[i]:
                hi_b[i] = x2
            if lo_b[i] > hi_b[i]:
                return False
            lo_t[i] = min(yi * lo_b[i], yi * hi_b[i])
            hi_t[i] = max(yi * lo_b[i], yi * hi_b[i])
    return True


class SetMembership:
    """The box of parameters consistent with every period measured so far (one follower).

    ``update(q, dq, tau_held)`` is called at tick k with the state and the torque held over
    [t_{k-1}, t_k] (the one computed at tick k - 1): it closes that period.  A
    contradiction (empty intersection: the plant did not hold that torque, or the model
    class is wrong) restores the original box, which contains the true parameters by the
    scenario contract.  ``changed`` counts how often the box moved enough (``rebuild``,
    a share of the original widths) for the caller to rebuild its model grid.
    """

    def __init__(self, model: ELModel, box: np.ndarray, T: float, rebuild: float = 0.02) -> None:
        self.model = model
        self.box0 = np.array(box, dtype=float)
        self.T = float(T)
        self.bounds = membership_bounds(model, self.box0)
        self.width0 = np.maximum(self.box0[:, 1] - self.box0[:, 0], 1e-300)
        self.rebuild = float(rebuild)
        # the box as Python floats (lo, hi per axis): update runs every step, p is 3
        self._lo0, self._hi0 = self.box0[:, 0].tolist(), self.box0[:, 1].tolist()
        self._lo, self._hi = list(self._lo0), list(self._hi0)
        self._tol = (self.rebuild * self.width0).tolist()  # how far a bound moves before a rebuild
        self._built = (list(self._lo), list(self._hi))
        self._last: tuple[list[float], list[float]] | None = None
        self._last_k: int | None = None
        self.resets = 0

    @property
    def box(self) -> np.ndarray:
        """The current box (p, 2): [lo, hi] per parameter (a new array)."""
        return np.array([self._lo, self._hi]).T

    def update(self, q: np.ndarray, dq: np.ndarray, tau_held: np.ndarray, k: int | None = None) -> bool:
        """Close the last period: ``tau_held`` was held since the last call's state; (q, dq) now.

        ``k`` (optional): the tick of (q, dq).  A call that is not the tick after the last one (a
        real-time follower that skipped ticks, or stepped twice on one measurement) closes no
        period: the slab is derived for one period T under one held torque.

        Returns True when the box moved by more than ``rebuild`` of a width since the last
        True (the caller's grid is then out of date).

        Python floats throughout (the numpy version's operations in its order: elementwise
        differences and quotients, norms as the in-order sums of squares numpy's dot of a
        2-vector computes); every follower calls this every step."""
        dq_l = np.asarray(dq, dtype=float).tolist()
        last, self._last = self._last, (np.asarray(q, dtype=float).tolist(), dq_l)
        last_k, self._last_k = self._last_k, k
        if last is None:
            return False
        tau_l = np.asarray(tau_held, dtype=float).tolist()
        if not (_finite(dq_l) and _finite(tau_l)):
            return False
        if k is not None and last_k is not None and k != last_k + 1:
            return False
        q0, dq0 = last
        T = self.T
        a = [(x - x0) / T for x, x0 in zip(dq_l, dq0)]
        eps = residual_bound(self.bounds, T, math.sqrt(_sq(dq0)), math.sqrt(_sq(tau_l)), math.sqrt(_sq(a)))
        if not math.isfinite(eps):
            return False
        lo, hi = list(self._lo), list(self._hi)
        if _shrink(lo, hi, self.model.regressor_rows(q0, dq0, a, dq0), tau_l, eps):
            self._lo, self._hi = lo, hi
        else:
            self._lo, self._hi = list(self._lo0), list(self._hi0)
            self.resets += 1
            lo, hi = self._lo, self._hi
        blo, bhi = self._built
        moved = False
        for i, tol in enumerate(self._tol):
            if abs(blo[i] - lo[i]) > tol or abs(bhi[i] - hi[i]) > tol:
                moved = True
                break
        if moved:
            self._built = (list(lo), list(hi))
        return moved


def _finite(xs: list[float]) -> bool:
    for x in xs:
        if not math.isfinite(x):
            return False
    return True


def _sq(xs: list[float]) -> float:
    """x . x summed in order (what numpy's dot of a 2-vector gives, bit for bit)."""
    s = 0.0
    for x in xs:
        s += x * x
    return s
