"""Interval arithmetic over the :mod:`wire.expr` AST: rigorous ranges of T(t) and T'(t).

Every node is evaluated on a time interval ``[t0, t1]`` as a pair of
intervals (value, derivative) in forward mode, so the derivative never needs
a symbolic AST.  Ranges are then tightened by branch and bound on
``[0, duration]`` (:func:`sup_bound`): an interval piece is split only while
its upper bound can still beat the best sampled value, so the returned bound
is rigorous (up to floating-point rounding, widened by a relative 1e-12) and
within ``tol`` of the true supremum.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Callable

from wire.expr import Expr
from wire.expr_parser import Bin, Call, Neg, Node, Num, Var

__all__ = ["Interval", "eval_interval", "sup_bound", "expr_bounds"]

_PI = math.pi


@dataclass(frozen=True)
class Interval:
    """Closed interval [lo, hi] (lo <= hi, possibly infinite)."""

    lo: float
    hi: float

    def __add__(self, o: "Interval") -> "Interval":
        return Interval(self.lo + o.lo, self.hi + o.hi)

    def __sub__(self, o: "Interval") -> "Interval":
        return Interval(self.lo - o.hi, self.hi - o.lo)

    def __neg__(self) -> "Interval":
        return Interval(-self.hi, -self.lo)

    def __mul__(self, o: "Interval") -> "Interval":
        ps = [_mul(a, b) for a in (self.lo, self.hi) for b in (o.lo, o.hi)]
        return Interval(min(ps), max(ps))

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi

    @property
    def mag(self) -> float:
        """max |x| over the interval."""
        return max(abs(self.lo), abs(self.hi))


def _mul(a: float, b: float) -> float:
    # 0 * inf = 0 in interval arithmetic (the factor is exactly zero)
    return 0.0 if a == 0.0 or b == 0.0 else a * b


def _point(x: float) -> Interval:
    return Interval(x, x)


def _hull(*xs: Interval) -> Interval:
    return Interval(min(x.lo for x in xs), max(x.hi for x in xs))


def _recip(b: Interval) -> Interval:
    if b.lo > 0.0 or b.hi < 0.0:
        return Interval(1.0 / b.hi, 1.0 / b.lo)
    return Interval(-math.inf, math.inf)


def _sin(x: Interval) -> Interval:
    if x.hi - x.lo >= 2.0 * _PI or not math.isfinite(x.lo) or not math.isfinite(x.hi):
        return Interval(-1.0, 1.0)
    lo, hi = min(math.sin(x.lo), math.sin(x.hi)), max(math.sin(x.lo), math.sin(x.hi))
    # maxima at pi/2 + 2 pi k, minima at -pi/2 + 2 pi k
    k = math.ceil((x.lo - _PI / 2.0) / (2.0 * _PI))
    if _PI / 2.0 + 2.0 * _PI * k <= x.hi:
        hi = 1.0
    k = math.ceil((x.lo + _PI / 2.0) / (2.0 * _PI))
    if -_PI / 2.0 + 2.0 * _PI * k <= x.hi:
        lo = -1.0
    return Interval(lo, hi)


def _cos(x: Interval) -> Interval:
    return _sin(Interval(x.lo + _PI / 2.0, x.hi + _PI / 2.0))


def _exp(x: Interval) -> Interval:
    return Interval(math.exp(min(x.lo, 700.0)), math.exp(min(x.hi, 700.0)) if x.hi < 700 else math.inf)


def _sqrt(x: Interval) -> Interval:
    if x.hi < 0.0:
        raise ValueError("sqrt of a negative interval")
    return Interval(math.sqrt(max(x.lo, 0.0)), math.sqrt(x.hi))


def _abs(x: Interval) -> Interval:
    if x.lo >= 0.0:
        return x
    if x.hi <= 0.0:
        return -x
    return Interval(0.0, max(-x.lo, x.hi))


def _powi(x: Interval, n: int) -> Interval:
    if n == 0:
        return _point(1.0)
    if n < 0:
        return _recip(_powi(x, -n))
    a, b = x.lo**n, x.hi**n
    if n % 2 == 1 or x.lo >= 0.0:
        return Interval(min(a, b), max(a, b))
    if x.hi <= 0.0:
        return Interval(min(a, b), max(a, b))
    return Interval(0.0, max(a, b))


def _log(x: Interval) -> Interval:
    if x.lo <= 0.0:
        raise ValueError("non-integer power of an interval that reaches 0")
    return Interval(math.log(x.lo), math.log(x.hi))


Pair = tuple[Interval, Interval]  # (value, d/dt)


def _const(node: Node) -> float | None:
    if isinstance(node, Num):
        return node.value
    if isinstance(node, Neg):
        v = _const(node.arg)
        return None if v is None else -v
    return None


def eval_interval(node: Node, t: Interval) -> Pair:
    """Ranges of an expression and of its time derivative for t in ``t``.

    Parameters
    ----------
    node : Node
        AST of :class:`wire.expr.Expr` (``expr.ast``).
    t : Interval
        Time interval.

    Returns
    -------
    (value, derivative) : tuple of Interval
        Enclosures of {f(s)} and {f'(s)} for s in t (forward-mode rules; at
        the kinks of abs/min/max the derivative enclosure is the hull of the
        one-sided derivatives).
    """
    if isinstance(node, Num):
        return _point(node.value), _point(0.0)
    if isinstance(node, Var):
        return t, _point(1.0)
    if isinstance(node, Neg):
        v, d = eval_interval(node.arg, t)
        return -v, -d
    if isinstance(node, Bin):
        a, da = eval_interval(node.left, t)
        b, db = eval_interval(node.right, t)
        if node.op == "+":
            return a + b, da + db
        if node.op == "-":
            return a - b, da - db
        if node.op == "*":
            return a * b, da * b + a * db
        if node.op == "/":
            rb = _recip(b)
            q = a * rb
            return q, (da - q * db) * rb
        c = _const(node.right)
        if c is not None and float(c).is_integer():
            n = int(c)
            return _powi(a, n), _point(float(n)) * _powi(a, n - 1) * da if n != 0 else _point(0.0)
        # a ** b = exp(b log a), a > 0
        la = _log(a)
        e = _exp(b * la)
        return e, e * (db * la + b * da * _recip(a))
    assert isinstance(node, Call)
    args = [eval_interval(x, t) for x in node.args]
    fn = node.func
    if fn in ("min", "max"):
        vals = [v for v, _ in args]
        if fn == "min":
            best = min(v.hi for v in vals)
            live = [i for i, v in enumerate(vals) if v.lo <= best]
            out = Interval(min(v.lo for v in vals), best)
        else:
            best = max(v.lo for v in vals)
            live = [i for i, v in enumerate(vals) if v.hi >= best]
            out = Interval(best, max(v.hi for v in vals))
        return out, _hull(*(args[i][1] for i in live))
    (v, d) = args[0]
    if fn == "sin":
        return _sin(v), _cos(v) * d
    if fn == "cos":
        return _cos(v), -(_sin(v) * d)
    if fn == "exp":
        e = _exp(v)
        return e, e * d
    if fn == "sqrt":
        r = _sqrt(v)
        return r, d * _recip(_point(2.0) * r)
    # abs
    if v.lo > 0.0:
        return v, d
    if v.hi < 0.0:
        return -v, -d
    return _abs(v), _hull(d, -d)


def sup_bound(
    f: Callable[[Interval], Interval],
    point: Callable[[float], float],
    t0: float,
    t1: float,
    tol: float = 1e-6,
    pieces: int = 256,
    max_iter: int = 200_000,
) -> tuple[float, float]:
    """Rigorous upper bound of sup f over [t0, t1] by branch and bound.

    Parameters
    ----------
    f : callable
        Interval extension: Interval -> enclosure of the range.
    point : callable
        Point evaluation, used for lower bounds (the value at piece midpoints).
    t0, t1 : float
        Time range.
    tol : float
        Stop when upper - lower <= tol.
    pieces : int
        Initial uniform split.
    max_iter : int
        Cap on splits (the bound stays rigorous, only looser).

    Returns
    -------
    upper, lower : float
        ``lower <= sup f <= upper``.
    """
    h = (t1 - t0) / pieces
    heap: list[tuple[float, float, float]] = []
    lower = -math.inf
    for i in range(pieces):
        a, b = t0 + i * h, t0 + (i + 1) * h if i < pieces - 1 else t1
        heapq.heappush(heap, (-f(Interval(a, b)).hi, a, b))
        lower = max(lower, point(0.5 * (a + b)))
    lower = max(lower, point(t0), point(t1))
    it = 0
    while heap and it < max_iter:
        negu, a, b = heap[0]
        if -negu - lower <= tol:
            break
        heapq.heappop(heap)
        mid = 0.5 * (a + b)
        lower = max(lower, point(mid))
        for lo, hi in ((a, mid), (mid, b)):
            heapq.heappush(heap, (-f(Interval(lo, hi)).hi, lo, hi))
        it += 1
    upper = -heap[0][0] if heap else lower
    upper = max(upper, lower)
    return upper + 1e-12 * max(1.0, abs(upper)), lower


def expr_bounds(expr: Expr, duration_s: float, tol: float = 1e-6) -> dict[str, float]:
    """Rigorous sup/inf of f and sup |f'| of an expression over [0, duration_s].

    Returns
    -------
    dict
        ``sup`` and ``inf`` (upper bound of sup f, lower bound of inf f),
        ``dsup`` (upper bound of sup |f'|) and the matching sampled values
        ``sup_lo``, ``inf_hi``, ``dsup_lo`` (so each bound is within tol).
    """
    node = expr.ast

    def val(t: Interval) -> Interval:
        return eval_interval(node, t)[0]

    def dabs(t: Interval) -> Interval:
        return _abs(eval_interval(node, t)[1])

    up, up_lo = sup_bound(val, expr, 0.0, duration_s, tol)
    neg_up, neg_lo = sup_bound(lambda t: -val(t), lambda t: -expr(t), 0.0, duration_s, tol)
    dup, dup_lo = sup_bound(dabs, lambda t: abs(expr.jet(t)[1]), 0.0, duration_s, tol)
    return {"sup": up, "sup_lo": up_lo, "inf": -neg_up, "inf_hi": -neg_lo, "dsup": dup, "dsup_lo": dup_lo}
