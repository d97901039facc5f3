"""Evaluators of the expression AST: plain values, exact jets, vectorised jets.

Each AST (:mod:`wire.expr_parser`) is compiled once into nested Python
closures, so evaluating a scenario quantity per tick costs no tree walk:

* :func:`compile_value` -- the value ``f(t)``;
* :func:`compile_jet` -- the second-order *jet* ``(f, f', f'')`` in ``t``
  (forward-mode automatic differentiation), which gives leaders' velocities and
  obstacles' accelerations exactly, not by finite differences;
* :func:`compile_jet_vec` -- the same jets over an array of times with numpy
  ufuncs, used to tabulate paths in blocks.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .expr_parser import Bin, Neg, Node, Num, Var

__all__ = ["Jet", "compile_value", "compile_jet", "compile_jet_vec", "is_const"]

Jet = tuple[float, float, float]


def compile_value(node: Node) -> Callable[[float], float]:
    """``t -> f(t)`` for the AST ``node``."""
    if isinstance(node, Num):
        v = node.value
        return lambda t: v
    if isinstance(node, Var):
        return lambda t: t
    if isinstance(node, Neg):
        f = compile_value(node.arg)
        return lambda t: -f(t)
    if isinstance(node, Bin):
        a, b = compile_value(node.left), compile_value(node.right)
        op = node.op
        if op == "+":
            return lambda t: a(t) + b(t)
        if op == "-":
            return lambda t: a(t) - b(t)
        if op == "*":
            return lambda t: a(t) * b(t)
        if op == "/":
            return lambda t: a(t) / b(t)
        return lambda t: a(t) ** b(t)
    fn = node.func
    fs = [compile_value(arg) for arg in node.args]
    if fn == "min":
        return lambda t: min(f(t) for f in fs)
    if fn == "max":
        return lambda t: max(f(t) for f in fs)
    g = {"sin": math.sin, "cos": math.cos, "exp": math.exp, "sqrt": math.sqrt, "abs": abs}[fn]
    f0 = fs[0]
    return lambda t: g(f0(t))


def _jet_pow(a: Jet, b: Jet, b_const: bool) -> Jet:
    if b_const:
        c = b[0]
        if c == 0.0:
            return (1.0, 0.0, 0.0)
        v = a[0] ** c
        d1 = c * a[0] ** (c - 1.0) * a[1] if a[1] != 0.0 or a[2] != 0.0 else 0.0
        d2 = (c * (c - 1.0) * a[0] ** (c - 2.0) * a[1] ** 2 + c * a[0] ** (c - 1.0) * a[2]) if (a[1] or a[2]) else 0.0
        return (v, d1, d2)
    # general case: a**b = exp(b log a), a > 0
    la = (math.log(a[0]), a[1] / a[0], a[2] / a[0] - (a[1] / a[0]) ** 2)
    p = _jet_mul(b, la)
    return _jet_exp(p)


def _jet_mul(a: Jet, b: Jet) -> Jet:
    return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2])


def _jet_div(a: Jet, b: Jet) -> Jet:
    q = a[0] / b[0]
    q1 = (a[1] - q * b[1]) / b[0]
    q2 = (a[2] - 2.0 * q1 * b[1] - q * b[2]) / b[0]
    return (q, q1, q2)


def _jet_exp(a: Jet) -> Jet:
    e = math.exp(a[0])
    return (e, e * a[1], e * (a[1] ** 2 + a[2]))


def _jet_unary(fn: str, a: Jet) -> Jet:
    x, x1, x2 = a
    if fn == "sin":
        s, c = math.sin(x), math.cos(x)
        return (s, c * x1, -s * x1 * x1 + c * x2)
    if fn == "cos":
        s, c = math.sin(x), math.cos(x)
        return (c, -s * x1, -c * x1 * x1 - s * x2)
    if fn == "exp":
        return _jet_exp(a)
    if fn == "sqrt":
        r = math.sqrt(x)
        if r == 0.0:
            return (0.0, math.inf if x1 else 0.0, math.inf if (x1 or x2) else 0.0)
        return (r, x1 / (2.0 * r), x2 / (2.0 * r) - x1 * x1 / (4.0 * r**3))
    # abs: derivative is sign(x) (taken as +1 at the kink, a measure-zero choice)
    sgn = -1.0 if x < 0.0 else 1.0
    return (abs(x), sgn * x1, sgn * x2)


def is_const(node: Node) -> bool:
    """Whether ``node`` does not depend on ``t`` (a constant exponent keeps ``a**c`` defined for a <= 0)."""
    if isinstance(node, Num):
        return True
    if isinstance(node, Var):
        return False
    if isinstance(node, Neg):
        return is_const(node.arg)
    if isinstance(node, Bin):
        return is_const(node.left) and is_const(node.right)
    return all(is_const(a) for a in node.args)


def compile_jet(node: Node) -> Callable[[float], Jet]:
    """``t -> (f(t), f'(t), f''(t))`` for the AST ``node`` (forward-mode, exact)."""
    if isinstance(node, Num):
        j = (node.value, 0.0, 0.0)
        return lambda t: j
    if isinstance(node, Var):
        return lambda t: (t, 1.0, 0.0)
    if isinstance(node, Neg):
        f = compile_jet(node.arg)

        def neg(t: float) -> Jet:
            v = f(t)
            return (-v[0], -v[1], -v[2])

        return neg
    if isinstance(node, Bin):
        a, b = compile_jet(node.left), compile_jet(node.right)
        op = node.op
        if op == "+":
            return lambda t: tuple(x + y for x, y in zip(a(t), b(t)))  # type: ignore[return-value]
        if op == "-":
            return lambda t: tuple(x - y for x, y in zip(a(t), b(t)))  # type: ignore[return-value]
        if op == "*":
            return lambda t: _jet_mul(a(t), b(t))
        if op == "/":
            return lambda t: _jet_div(a(t), b(t))
        b_const = is_const(node.right)
        return lambda t: _jet_pow(a(t), b(t), b_const)
    fn = node.func
    fs = [compile_jet(arg) for arg in node.args]
    if fn in ("min", "max"):
        pick = min if fn == "min" else max
        return lambda t: pick((f(t) for f in fs), key=lambda j: j[0])
    f0 = fs[0]
    return lambda t: _jet_unary(fn, f0(t))


def compile_jet_vec(node: Node) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Jets over an array of times (numpy ufuncs): used to tabulate paths in blocks."""
    if isinstance(node, Num):
        v = node.value
        return lambda t: (np.full_like(t, v), np.zeros_like(t), np.zeros_like(t))
    if isinstance(node, Var):
        return lambda t: (t.copy(), np.ones_like(t), np.zeros_like(t))
    if isinstance(node, Neg):
        f = compile_jet_vec(node.arg)

        def neg(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a = f(t)
            return (-a[0], -a[1], -a[2])

        return neg
    if isinstance(node, Bin):
        fa, fb = compile_jet_vec(node.left), compile_jet_vec(node.right)
        op = node.op

        def binary(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a, b = fa(t), fb(t)
            if op == "+":
                return (a[0] + b[0], a[1] + b[1], a[2] + b[2])
            if op == "-":
                return (a[0] - b[0], a[1] - b[1], a[2] - b[2])
            if op == "*":
                return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2])
            if op == "/":
                q = a[0] / b[0]
                q1 = (a[1] - q * b[1]) / b[0]
                return (q, q1, (a[2] - 2.0 * q1 * b[1] - q * b[2]) / b[0])
            if is_const(node.right):
                c = float(b[0].flat[0]) if b[0].size else 0.0
                if c == 0.0:
                    return (np.ones_like(t), np.zeros_like(t), np.zeros_like(t))
                with np.errstate(divide="ignore", invalid="ignore"):
                    p1 = np.where((a[1] != 0) | (a[2] != 0), c * a[0] ** (c - 1.0), 0.0)
                    p2 = np.where((a[1] != 0) | (a[2] != 0), c * (c - 1.0) * a[0] ** (c - 2.0), 0.0)
                return (a[0] ** c, p1 * a[1], p2 * a[1] ** 2 + p1 * a[2])
            la = (np.log(a[0]), a[1] / a[0], a[2] / a[0] - (a[1] / a[0]) ** 2)
            pr = (b[0] * la[0], b[1] * la[0] + b[0] * la[1], b[2] * la[0] + 2.0 * b[1] * la[1] + b[0] * la[2])
            e = np.exp(pr[0])
            return (e, e * pr[1], e * (pr[1] ** 2 + pr[2]))

        return binary
    fn = node.func
    fs = [compile_jet_vec(arg) for arg in node.args]
    if fn in ("min", "max"):
        better = np.less if fn == "min" else np.greater

        def pick(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            best = fs[0](t)
            for f in fs[1:]:
                cand = f(t)
                take = better(cand[0], best[0])
                best = tuple(np.where(take, c, b) for c, b in zip(cand, best))  # type: ignore[assignment]
            return best

        return pick
    f0 = fs[0]

    def unary(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, x1, x2 = f0(t)
        if fn == "sin":
            sn, cs = np.sin(x), np.cos(x)
            return (sn, cs * x1, -sn * x1 * x1 + cs * x2)
        if fn == "cos":
            sn, cs = np.sin(x), np.cos(x)
            return (cs, -sn * x1, -cs * x1 * x1 - sn * x2)
        if fn == "exp":
            e = np.exp(x)
            return (e, e * x1, e * (x1 * x1 + x2))
        if fn == "sqrt":
            r = np.sqrt(x)
            return (r, x1 / (2.0 * r), x2 / (2.0 * r) - x1 * x1 / (4.0 * r**3))
        sgn = np.where(x < 0.0, -1.0, 1.0)
        return (np.abs(x), sgn * x1, sgn * x2)

    return unary
