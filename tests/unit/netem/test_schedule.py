"""Delay schedules and link emulation (Assumption 2, Section V formulas)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from netem.link import Impairments, Inbox, Link, unit_hash
from netem.schedule import DelaySchedule, due_tick
from wire.bounds import rate_bound, value_bound
from wire.expr import Expr

SECTION_V = [
    "0.2*cos(t) + 0.1",
    "0.1*cos(t) + 0.2",
    "0.2*cos(t) + 0.2",
    "0.1*sin(t) + 0.2",
    "0.2*sin(t) + 0.1*cos(0.5*t) + 0.1",
    "0.1*sin(0.6*t) + 0.15*cos(0.7*t)",
    "0.1*sin(0.95*t) + 0.16",
    "0.25*sin(0.4*t) + 0.1*cos(0.6*t)",
]


@pytest.mark.parametrize("ci, text", list(enumerate(SECTION_V)))
def test_noise_bounded_and_rate_bound_holds(ci: int, text: str) -> None:
    sched = DelaySchedule(Expr(text), 0.1, 0.5, seed=3, class_index=ci)
    ts = np.arange(0.0, 300.0, 0.01)
    noise = np.array([sched.noise(t) for t in ts])
    assert noise.min() >= 0.0 and noise.max() <= 0.1
    raw = np.array([sched.raw(t) for t in ts])
    clipped = np.array([sched(t) for t in ts])
    assert clipped.min() >= 0.0
    np.testing.assert_allclose(clipped, np.maximum(raw, 0.0))
    observed_rate = np.abs(np.diff(raw) / 0.01).max()
    assert observed_rate <= rate_bound(Expr(text), 0.1, 0.5, 300.0) + 1e-6
    lo, hi = value_bound(Expr(text), 0.1, 300.0)
    assert lo <= raw.min() + 1e-9 and raw.max() <= hi + 1e-9


def test_section_v_formulas_go_negative() -> None:
    """Several printed delays are negative at times: the clip is needed."""
    negative = [text for text in SECTION_V if value_bound(Expr(text), 0.0, 50.0)[0] < -0.05]
    assert len(negative) >= 3


def test_noise_differs_by_seed_and_class() -> None:
    e = Expr("0.1")
    a = DelaySchedule(e, 0.1, 0.5, seed=1, class_index=0)
    b = DelaySchedule(e, 0.1, 0.5, seed=2, class_index=0)
    c = DelaySchedule(e, 0.1, 0.5, seed=1, class_index=1)
    assert a(5.0) != b(5.0) and a(5.0) != c(5.0)
    assert a(5.0) == DelaySchedule(e, 0.1, 0.5, seed=1, class_index=0)(5.0)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.0, 2.0), st.sampled_from([0.005, 0.01, 0.02]))
def test_due_tick_is_first_tick_at_or_after_arrival(seq: int, delay: float, dt: float) -> None:
    due = due_tick(seq, delay, dt)
    assert due >= seq + 1
    arrival = seq * dt + delay
    # due tick is not before the arrival (up to float rounding) and the tick before it is
    assert due * dt >= arrival - 1e-9 * max(1.0, arrival) or due == seq + 1
    if due > seq + 1:
        assert (due - 1) * dt < arrival + 1e-9 * max(1.0, arrival)


def test_link_impairments_are_seeded_and_rates_match() -> None:
    sched = DelaySchedule(Expr("0.05"), 0.0, 0.5, 0, 0)
    imp = Impairments(loss=0.2, duplicate=0.1, reorder=0.1, jitter_s=0.02)
    link = Link(1, 2, sched, 0.01, imp, seed=7)
    outcomes = [link.due_ticks(s) for s in range(20000)]
    lost = sum(1 for o in outcomes if not o) / len(outcomes)
    dup = sum(1 for o in outcomes if len(o) == 2) / len(outcomes)
    assert lost == pytest.approx(0.2, abs=0.015)
    assert dup == pytest.approx(0.1 * 0.8, abs=0.015)
    assert outcomes == [Link(1, 2, sched, 0.01, imp, seed=7).due_ticks(s) for s in range(20000)]
    assert outcomes != [Link(1, 2, sched, 0.01, imp, seed=8).due_ticks(s) for s in range(20000)]
    clean = Link(1, 2, sched, 0.01, Impairments(), seed=7)
    assert all(clean.due_ticks(s) == [s + 5] for s in range(100))


def test_inbox_releases_in_due_order() -> None:
    box: Inbox[str] = Inbox()
    box.push(5, "a")
    box.push(3, "b")
    box.push(5, "c")
    assert box.pop_due(2) == []
    assert box.pop_due(4) == ["b"]
    assert box.pop_due(10) == ["a", "c"]
    assert len(box) == 0


def test_unit_hash_uniform() -> None:
    xs = np.array([unit_hash(1, 2, i) for i in range(20000)])
    assert 0.0 <= xs.min() and xs.max() < 1.0
    assert abs(xs.mean() - 0.5) < 0.01
    assert math.isclose(np.var(xs), 1 / 12, rel_tol=0.05)


def test_memo_returns_what_the_expression_gives() -> None:
    """The memo of T(t) never changes a value: same numbers, in any order, past its size."""
    from netem.schedule import _MEMO_SIZE

    sched = DelaySchedule(Expr("0.2*sin(t) + 0.1"), 0.1, 2.0, 7, 3)
    ts = [k * 0.02 for k in range(3 * _MEMO_SIZE)]
    fresh = [max(0.0, sched.raw(t)) for t in ts]
    assert [sched(t) for t in ts] == fresh
    assert [sched(t) for t in reversed(ts)] == fresh[::-1]
    assert len(sched._memo) <= _MEMO_SIZE
