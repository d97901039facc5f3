"""Interval bounds of delay expressions vs dense sampling and exact jets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire.interval import Interval, eval_interval, expr_bounds
from wire.expr import Expr

EXPRS = [
    "0.2*sin(t) + 0.1*cos(0.5*t) + 0.1",
    "0.25*sin(0.4*t) + 0.1*cos(0.6*t)",
    "abs(0.3*sin(t) - 0.1)",
    "max(0.1, 0.2*cos(t)) + min(0.05*t, 0.3)",
    "sqrt(1 + 0.5*sin(t)**2) / (2 + cos(0.3*t))",
    "exp(-0.1*t) * (0.2 + 0.1*sin(2*t))",
    "(1 + 0.1*sin(t))**1.5 - 1",
    "0.1*t**2 - 0.3*t",
]


@pytest.mark.parametrize("text", EXPRS)
def test_enclosure_contains_samples(text: str) -> None:
    e = Expr(text)
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.uniform(0.0, 20.0)
        b = a + rng.uniform(0.0, 2.0)
        v, d = eval_interval(e.ast, Interval(a, b))
        for t in np.linspace(a, b, 25):
            val, der, _ = e.jet(float(t))
            assert v.lo - 1e-12 <= val <= v.hi + 1e-12
            assert d.lo - 1e-12 <= der <= d.hi + 1e-12


@pytest.mark.parametrize("text", EXPRS)
def test_branch_and_bound_is_tight(text: str) -> None:
    e = Expr(text)
    b = expr_bounds(e, 20.0, tol=1e-5)
    ts = np.linspace(0.0, 20.0, 8001)
    vals = np.array([e(t) for t in ts])
    ders = np.array([abs(e.jet(float(t))[1]) for t in ts])
    # rigorous: never below the samples; tight: within tol + grid error of the sampled extremum
    assert b["sup"] >= vals.max() - 1e-12 and b["sup"] - vals.max() < 1e-3
    assert b["inf"] <= vals.min() + 1e-12 and vals.min() - b["inf"] < 1e-3
    assert b["dsup"] >= ders.max() - 1e-12 and b["dsup"] - ders.max() < 5e-3


def test_closed_form() -> None:
    # sup of a*cos(t) + c is a + c once t passes 2 pi; sup |d/dt| of a sin(w t) is a w
    b = expr_bounds(Expr("0.2*cos(t) + 0.1"), 900.0)
    assert b["sup"] == pytest.approx(0.3, abs=1e-4) and b["sup"] >= 0.3
    b = expr_bounds(Expr("0.25*sin(0.4*t)"), 900.0)
    assert b["dsup"] == pytest.approx(0.1, abs=1e-4) and b["dsup"] >= 0.1


@settings(max_examples=40, deadline=None)
@given(
    amp=st.floats(0.01, 1.0), w=st.floats(0.05, 3.0), ph=st.floats(0.0, 6.3), off=st.floats(-1.0, 1.0),
    a=st.floats(0.0, 50.0), width=st.floats(0.0, 10.0),
)
def test_sin_enclosure_property(amp: float, w: float, ph: float, off: float, a: float, width: float) -> None:
    e = Expr(f"{amp}*sin({w}*t + {ph}) + {off}")
    v, d = eval_interval(e.ast, Interval(a, a + width))
    for t in np.linspace(a, a + width, 50):
        assert v.lo - 1e-9 <= e(t) <= v.hi + 1e-9
        assert d.lo - 1e-9 <= e.jet(float(t))[1] <= d.hi + 1e-9
    assert v.hi - v.lo <= 2 * amp + 1e-9 and math.isfinite(d.hi)
