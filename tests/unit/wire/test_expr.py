"""The safe expression language: whitelist parsing and exact jets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire.expr import Expr, ExprError


@pytest.mark.parametrize(
    "text, t, expected",
    [
        ("1 + 2*3", 0.0, 7.0),
        ("-2**2", 0.0, -4.0),  # Python precedence: ** binds tighter than unary minus
        ("2**3**2", 0.0, 512.0),  # right associative
        ("(1 + t) / 2", 3.0, 2.0),
        ("min(t, 3, 5) + max(1, t)", 4.0, 7.0),
        ("sqrt(abs(-16)) + exp(0) + sin(pi/2) + cos(0)", 0.0, 7.0),
        ("3.6e-4*t**2", 10.0, 0.036),
        (".5 + 1.", 0.0, 1.5),
    ],
)
def test_values(text: str, t: float, expected: float) -> None:
    assert Expr(text)(t) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("__import__('os')", "unexpected character"),
        ("__import__", "unknown name '__import__'"),
        ("t.real", "unexpected character"),
        ("x + 1", "unknown name 'x'"),
        ("sin(t", "expected ')'"),
        ("1 +", "unexpected end"),
        ("sin(1, 2)", "takes 1 argument"),
        ("max(1)", "at least 2"),
        ("1 2", "unexpected"),
        ("", "empty"),
        ("lambda: 1", "unexpected character ':'"),
        ("lambda", "unknown name 'lambda'"),
        ("t[0]", "unexpected character"),
    ],
)
def test_rejections(text: str, fragment: str) -> None:
    with pytest.raises(ExprError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        Expr(text)


PAPER_EXPRS = [
    "60 + 45*cos(pi - pi*t/600) - 10",
    "0.18*t",
    "-3.6e-4*t**2",
    "60 + 39*sin(0.002*t)",
    "13*sin(0.01*t - 5) + 30",
    "0.25*sin(0.4*t) + 0.1*cos(0.6*t)",
    "sqrt(1 + t*t) * exp(-t/50) / (2 + cos(t))",
    "(1 + t)**1.5 - t**0.5 * 2",
    "(2 + sin(t))**(1 + 0.1*t)",
]


@pytest.mark.parametrize("text", PAPER_EXPRS)
@pytest.mark.parametrize("t", [0.3, 7.0, 123.4])
def test_jet_matches_finite_differences(text: str, t: float) -> None:
    e = Expr(text)
    v, d1, d2 = e.jet(t)
    h = 1e-4
    assert v == pytest.approx(e(t), rel=1e-12, abs=1e-12)
    assert d1 == pytest.approx((e(t + h) - e(t - h)) / (2 * h), rel=1e-6, abs=1e-7)
    assert d2 == pytest.approx((e(t + h) - 2 * e(t) + e(t - h)) / h**2, rel=1e-3, abs=1e-5)


@pytest.mark.parametrize("text", PAPER_EXPRS)
def test_vector_jets_match_scalar_jets(text: str) -> None:
    e = Expr(text)
    ts = np.linspace(0.1, 50.0, 17)
    table = e.jet_array(ts)
    scalar = np.array([e.jet(t) for t in ts]).T
    np.testing.assert_allclose(table, scalar, rtol=1e-12, atol=1e-12)


_leaf = st.one_of(st.just("t"), st.floats(0.1, 5.0).map(lambda x: f"{x:.3f}"))


def _combine(children: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    return st.one_of(
        st.tuples(children, st.sampled_from(["+", "-", "*"]), children).map(lambda x: f"({x[0]} {x[1]} {x[2]})"),
        st.tuples(st.sampled_from(["sin", "cos"]), children).map(lambda x: f"{x[0]}({x[1]})"),
    )


@settings(max_examples=80, deadline=None)
@given(st.recursive(_leaf, _combine, max_leaves=8), st.floats(0.0, 3.0))
def test_random_expressions_derivative(text: str, t: float) -> None:
    e = Expr(text)
    _, d1, _ = e.jet(t)
    h = 1e-5
    fd = (e(t + h) - e(t - h)) / (2 * h)
    assert math.isclose(d1, fd, rel_tol=1e-4, abs_tol=1e-4 * (1 + abs(e(t))))
