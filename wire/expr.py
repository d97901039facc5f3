"""A small, safe expression language for time-varying scenario quantities.

Scenario files describe leader paths, obstacle paths and delay schedules as
expressions in ``t``.  User text is never handed to ``eval``: it is tokenised
and parsed by a whitelist grammar into a tiny AST (:mod:`wire.expr_parser`,
which also documents the grammar), which is then compiled into nested Python
closures (:mod:`wire.expr_eval`).

Besides plain evaluation, every expression can be evaluated as a second-order
*jet* ``(f, f', f'')`` in ``t`` (forward-mode automatic differentiation), which
gives leaders' velocities and obstacles' accelerations exactly.

:class:`Expr` is the one type the rest of the code uses; the AST node classes
live in :mod:`wire.expr_parser`.
"""

from __future__ import annotations

import numpy as np

from .expr_eval import Jet, compile_jet, compile_jet_vec, compile_value, is_const
from .expr_parser import ExprError, Node, parse_ast

__all__ = ["ExprError", "Expr", "parse"]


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
        ast = parse_ast(text)
        self.text = text
        self.ast: Node = ast
        # compiled once: paths and delay schedules are evaluated every tick
        self._value = compile_value(ast)
        self._jet = compile_jet(ast)
        self._jet_vec = compile_jet_vec(ast)

    def __call__(self, t: float) -> float:
        """Value at time ``t``; :class:`ExprError` if it is not a float64 number there (overflow,
        division by zero, ``sqrt`` of a negative number, a negative number to a fractional power)."""
        try:
            # float(): a negative base to a fractional power is a Python complex, refused here
            return float(self._value(float(t)))
        except (OverflowError, ZeroDivisionError, ValueError, TypeError) as exc:
            raise ExprError(f"{self.text!r} cannot be evaluated at t = {float(t):g}: {_why(exc)}") from None

    def jet(self, t: float) -> Jet:
        """Value, first and second time derivative at ``t``; :class:`ExprError` as for a value."""
        try:
            v = self._jet(float(t))
            return (float(v[0]), float(v[1]), float(v[2]))
        except (OverflowError, ZeroDivisionError, ValueError, TypeError) as exc:
            raise ExprError(f"{self.text!r} cannot be evaluated at t = {float(t):g}: {_why(exc)}") from None

    def jet_array(self, ts: np.ndarray) -> np.ndarray:
        """Jets at every time of ``ts``: array (3, len(ts)) of value, d/dt, d2/dt2."""
        t = np.asarray(ts, dtype=float)
        with np.errstate(all="ignore"):
            v = self._jet_vec(t)
        return np.stack([np.broadcast_to(np.asarray(x, dtype=float), t.shape) for x in v])

    @property
    def is_constant(self) -> bool:
        return is_const(self.ast)

    def __repr__(self) -> str:
        return f"Expr({self.text!r})"


def _why(exc: Exception) -> str:
    """One line for an evaluation error (math's "domain error", float() of a complex number)."""
    return "not a real number" if isinstance(exc, TypeError) else str(exc)


def parse(text: str) -> Expr:
    """Parse and compile ``text``; see :class:`Expr`."""
    return Expr(text)
