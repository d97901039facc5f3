"""A small, safe expression language for time-varying scenario quantities.

Scenario files describe leader paths, obstacle paths and delay schedules as
expressions in ``t``.  User text is never handed to ``eval``: it is tokenised
and parsed by a whitelist grammar into a tiny AST, which is then compiled into
nested Python closures.

Grammar (Python precedence, ``**`` binds tighter than unary minus)::

    expr   := term (('+' | '-') term)*
    term   := unary (('*' | '/') unary)*
    unary  := ('-' | '+') unary | power
    power  := atom ('**' unary)?
    atom   := NUMBER | 't' | 'pi' | FUNC '(' expr (',' expr)* ')' | '(' expr ')'

with FUNC one of ``sin cos exp sqrt abs min max``.

Besides plain evaluation, every expression can be evaluated as a second-order
*jet* ``(f, f', f'')`` in ``t`` (forward-mode automatic differentiation), which
gives leaders' velocities and obstacles' accelerations exactly.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np

__all__ = [
    "ExprError",
    "Expr",
    "parse",
    "Num",
    "Var",
    "Neg",
    "Bin",
    "Call",
]

Jet = tuple[float, float, float]

FUNCTIONS = {"sin": 1, "cos": 1, "exp": 1, "sqrt": 1, "abs": 1, "min": -1, "max": -1}
CONSTANTS = {"pi": math.pi}

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_]\w*)"
    r"|(?P<op>\*\*|[-+*/(),]))"
)


class ExprError(ValueError):
    """Raised for any expression that is not in the language."""


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Var:
    """The time variable ``t``."""


@dataclass(frozen=True)
class Neg:
    arg: "Node"


@dataclass(frozen=True)
class Bin:
    op: str  # one of + - * / **
    left: "Node"
    right: "Node"


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple["Node", ...]


Node = Union[Num, Var, Neg, Bin, Call]


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    text = text.rstrip()
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None or match.end() == pos:
            raise ExprError(f"unexpected character {text[pos:].lstrip()[:1]!r} at column {pos + 1}")
        kind = match.lastgroup or ""
        tokens.append((kind, match.group(kind), match.start(kind) + 1))
        pos = match.end()
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.tokens = _tokenize(text)
        self.i = 0

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str, int]:
        tok = self.peek()
        if tok is None:
            raise ExprError("unexpected end of expression" + (f", expected {value!r}" if value else ""))
        if value is not None and tok[1] != value:
            raise ExprError(f"expected {value!r} at column {tok[2]}, found {tok[1]!r}")
        self.i += 1
        return tok

    def expr(self) -> Node:
        node = self.term()
        while (tok := self.peek()) is not None and tok[1] in "+-" and tok[0] == "op":
            self.take()
            node = Bin(tok[1], node, self.term())
        return node

    def term(self) -> Node:
        node = self.unary()
        while (tok := self.peek()) is not None and tok[1] in ("*", "/"):
            self.take()
            node = Bin(tok[1], node, self.unary())
        return node

    def unary(self) -> Node:
        tok = self.peek()
        if tok is not None and tok[1] in ("-", "+"):
            self.take()
            arg = self.unary()
            return Neg(arg) if tok[1] == "-" else arg
        return self.power()

    def power(self) -> Node:
        base = self.atom()
        tok = self.peek()
        if tok is not None and tok[1] == "**":
            self.take()
            return Bin("**", base, self.unary())
        return base

    def atom(self) -> Node:
        kind, value, col = self.take()
        if kind == "num":
            return Num(float(value))
        if kind == "name":
            if value == "t":
                return Var()
            if value in CONSTANTS:
                return Num(CONSTANTS[value])
            if value in FUNCTIONS:
                self.take("(")
                args = [self.expr()]
                while (tok := self.peek()) is not None and tok[1] == ",":
                    self.take()
                    args.append(self.expr())
                self.take(")")
                arity = FUNCTIONS[value]
                if arity > 0 and len(args) != arity:
                    raise ExprError(f"{value}() takes {arity} argument, got {len(args)} (column {col})")
                if arity < 0 and len(args) < 2:
                    raise ExprError(f"{value}() takes at least 2 arguments (column {col})")
                return Call(value, tuple(args))
            raise ExprError(f"unknown name {value!r} at column {col} (allowed: t, pi, {', '.join(FUNCTIONS)})")
        if value == "(":
            node = self.expr()
            self.take(")")
            return node
        raise ExprError(f"unexpected {value!r} at column {col}")


def _compile_value(node: Node) -> Callable[[float], float]:
    if isinstance(node, Num):
        v = node.value
        return lambda t: v
    if isinstance(node, Var):
        return lambda t: t
    if isinstance(node, Neg):
        f = _compile_value(node.arg)
        return lambda t: -f(t)
    if isinstance(node, Bin):
        a, b = _compile_value(node.left), _compile_value(node.right)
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
    fs = [_compile_value(arg) for arg in node.args]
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


def _is_const(node: Node) -> bool:
    if isinstance(node, Num):
        return True
    if isinstance(node, Var):
        return False
    if isinstance(node, Neg):
        return _is_const(node.arg)
    if isinstance(node, Bin):
        return _is_const(node.left) and _is_const(node.right)
    return all(_is_const(a) for a in node.args)


def _compile_jet(node: Node) -> Callable[[float], Jet]:
    if isinstance(node, Num):
        j = (node.value, 0.0, 0.0)
        return lambda t: j
    if isinstance(node, Var):
        return lambda t: (t, 1.0, 0.0)
    if isinstance(node, Neg):
        f = _compile_jet(node.arg)

        def neg(t: float) -> Jet:
            v = f(t)
            return (-v[0], -v[1], -v[2])

        return neg
    if isinstance(node, Bin):
        a, b = _compile_jet(node.left), _compile_jet(node.right)
        op = node.op
        if op == "+":
            return lambda t: tuple(x + y for x, y in zip(a(t), b(t)))  # type: ignore[return-value]
        if op == "-":
            return lambda t: tuple(x - y for x, y in zip(a(t), b(t)))  # type: ignore[return-value]
        if op == "*":
            return lambda t: _jet_mul(a(t), b(t))
        if op == "/":
            return lambda t: _jet_div(a(t), b(t))
        b_const = _is_const(node.right)
        return lambda t: _jet_pow(a(t), b(t), b_const)
    fn = node.func
    fs = [_compile_jet(arg) for arg in node.args]
    if fn in ("min", "max"):
        pick = min if fn == "min" else max
        return lambda t: pick((f(t) for f in fs), key=lambda j: j[0])
    f0 = fs[0]
    return lambda t: _jet_unary(fn, f0(t))


def _compile_jet_vec(node: Node) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Jets over an array of times (numpy ufuncs): used to tabulate paths in blocks."""
    if isinstance(node, Num):
        v = node.value
        return lambda t: (np.full_like(t, v), np.zeros_like(t), np.zeros_like(t))
    if isinstance(node, Var):
        return lambda t: (t.copy(), np.ones_like(t), np.zeros_like(t))
    if isinstance(node, Neg):
        f = _compile_jet_vec(node.arg)

        def neg(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a = f(t)
            return (-a[0], -a[1], -a[2])

        return neg
    if isinstance(node, Bin):
        fa, fb = _compile_jet_vec(node.left), _compile_jet_vec(node.right)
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
            if _is_const(node.right):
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
    fs = [_compile_jet_vec(arg) for arg in node.args]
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


class Expr:
    """A parsed, compiled expression in ``t``.

    Parameters
    ----------
    text : str
        Source text, e.g. ``"60 + 45*cos(pi - pi*t/600)"``.

    Raises
    ------
    ExprError
        If the text is not in the language (unknown name, bad syntax).
    """

    __slots__ = ("text", "ast", "_value", "_jet", "_jet_vec")

    def __init__(self, text: str) -> None:
        if not isinstance(text, str):
            raise ExprError(f"expected an expression string, got {type(text).__name__}")
        if len(text) > 2000:
            raise ExprError("expression longer than 2000 characters")
        parser = _Parser(text)
        if parser.peek() is None:
            raise ExprError("empty expression")
        ast = parser.expr()
        if parser.peek() is not None:
            tok = parser.peek()
            assert tok is not None
            raise ExprError(f"unexpected {tok[1]!r} at column {tok[2]}")
        self.text = text
        self.ast: Node = ast
        self._value = _compile_value(ast)
        self._jet = _compile_jet(ast)
        self._jet_vec = _compile_jet_vec(ast)

    def __call__(self, t: float) -> float:
        """Value at time ``t``."""
        return self._value(float(t))

    def jet(self, t: float) -> Jet:
        """Value, first and second time derivative at ``t``."""
        v = self._jet(float(t))
        return (float(v[0]), float(v[1]), float(v[2]))

    def jet_array(self, ts: np.ndarray) -> np.ndarray:
        """Jets at every time of ``ts``: array (3, len(ts)) of value, d/dt, d2/dt2."""
        t = np.asarray(ts, dtype=float)
        with np.errstate(all="ignore"):
            v = self._jet_vec(t)
        return np.stack([np.broadcast_to(np.asarray(x, dtype=float), t.shape) for x in v])

    @property
    def is_constant(self) -> bool:
        return _is_const(self.ast)

    def __repr__(self) -> str:
        return f"Expr({self.text!r})"


def parse(text: str) -> Expr:
    """Parse and compile ``text``; see :class:`Expr`."""
    return Expr(text)
