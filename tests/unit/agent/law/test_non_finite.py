"""No NaN out of the safety filter on any path (issue 13): non-finite values in every argument
of ``SafetyQP.solve``, of every filter variant's step and of the controller's step give a
finite torque inside the actuator box.

The expectations are the contract, not the code's numbers: finite, ``|tau_j| <= tau_max``, and
a non-finite nominal torque or bound is the counted fallback (mode ``brake``) whose torque is
the brake with non-finite entries read as 0, clipped to the box.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.law.controller import FollowerController
from agent.safety.filters import make_filter
from agent.setup import follower_specs
from agent.spec import FollowerSpec, NeighborState, ObstacleState
from plant.qp import SafetyQP
from wire.scenario import load_scenario

CROSSING = Path(__file__).resolve().parents[3] / "data" / "crossing.toml"
TAU_MAX = 10.0
BAD = [math.nan, math.inf, -math.inf]

#: modest and bounded: the default suite stays fast; derandomized so CI sees the same cases.  No
#: deadline: speed is measured in bench/, not in tests (a 5 s deadline failed a mutation run's stats
#: pass at idle priority on the shared machine: one example took 9.8 s there)
FAST = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


@st.composite
def vectors(draw: st.DrawFn, n: int, scale: float = 50.0, bad: bool = True) -> np.ndarray:
    """A length-n vector of moderate floats, with up to two entries replaced by NaN or +-inf."""
    x = np.array(draw(st.lists(st.floats(-scale, scale), min_size=n, max_size=n)), dtype=float)
    if bad and n:
        for i in draw(st.lists(st.integers(0, n - 1), max_size=2)):
            x[i] = draw(st.sampled_from(BAD))
    return x


def in_box(tau: np.ndarray, tau_max: float) -> bool:
    return bool(np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= tau_max))


# -- SafetyQP.solve ------------------------------------------------------------------------------

@st.composite
def qp_cases(draw: st.DrawFn) -> dict:
    d, nb = 2, draw(st.integers(0, 4))
    lo_hi = np.sort(draw(vectors(2 * d, TAU_MAX, bad=False)).reshape(2, d), axis=0)
    lo, hi = lo_hi[0], lo_hi[1]
    for v in (lo, hi):  # a bound with a non-finite entry now and then
        if draw(st.booleans()):
            v[draw(st.integers(0, d - 1))] = draw(st.sampled_from(BAD))
    sens = draw(st.booleans())
    return dict(
        sens=sens, nb=nb,
        tau_bar=draw(vectors(d, 100.0)),
        G=draw(vectors(nb * d)).reshape(nb, d),
        h=draw(vectors(nb)),
        brake=draw(vectors(d)),
        W=np.abs(draw(vectors(nb * d, 1.0)).reshape(nb, d)) if sens else None,
        tau_ref=draw(vectors(d, TAU_MAX)) if sens else None,
        lo=lo if draw(st.booleans()) else None,
        hi=hi if draw(st.booleans()) else None,
        priority=draw(vectors(nb, 5.0)) if draw(st.booleans()) else None,
    )


_QPS: dict[tuple[int, bool], SafetyQP] = {}


@FAST
@given(qp_cases())
def test_solve_output_is_finite_in_the_box_for_any_input(case: dict) -> None:
    key = (case["nb"], case["sens"])
    if key not in _QPS:  # PIQP set-up once per shape (update() re-uses it, as the filters do)
        _QPS[key] = SafetyQP(2, case["nb"], TAU_MAX, 1e6, case["sens"], slack_rows=2)
    qp = _QPS[key]
    res = qp.solve(case["tau_bar"], case["G"], case["h"], case["brake"], case["W"], case["tau_ref"],
                   case["lo"], case["hi"], case["priority"])
    assert in_box(res.tau, TAU_MAX), res
    assert res.mode in ("nominal", "qp", "slack", "brake")
    lo = np.full(2, -TAU_MAX) if case["lo"] is None else case["lo"]
    hi = np.full(2, TAU_MAX) if case["hi"] is None else case["hi"]
    if case["sens"]:
        inputs = [case["tau_bar"], lo, hi, case["tau_ref"]]
    else:
        inputs = [case["tau_bar"], lo, hi]
    if not all(np.all(np.isfinite(v)) for v in inputs):
        assert res.mode == "brake" and res.status == "non_finite" and res.solve_ns == 0
        # the brake with NaN read as 0 and +-inf as the box edge, clipped to the finite bounds
        for j in range(2):
            b = case["brake"][j]
            b = 0.0 if math.isnan(b) else b
            lo_j = lo[j] if math.isfinite(lo[j]) else -TAU_MAX
            hi_j = hi[j] if math.isfinite(hi[j]) else TAU_MAX
            assert res.tau[j] == min(max(b, lo_j, -TAU_MAX), hi_j, TAU_MAX)


def test_a_nan_nominal_torque_without_rows_brakes() -> None:
    """Without barrier rows the filter must not hand a NaN tau_bar back as the torque (the clip keeps NaN)."""
    qp = SafetyQP(2, 0, TAU_MAX, 1e6)
    res = qp.solve(np.array([math.nan, 1.0]), np.zeros((0, 2)), np.zeros(0), np.array([-3.0, 40.0]))
    assert res.mode == "brake" and res.status == "non_finite"
    np.testing.assert_array_equal(res.tau, [-3.0, 10.0])


def test_a_nan_bound_is_not_feasible() -> None:
    """A NaN lower bound must not pass the feasibility test (NaN comparisons are False)."""
    qp = SafetyQP(2, 1, TAU_MAX, 1e6)
    res = qp.solve(np.array([5.0, 0.0]), np.array([[1.0, 0.0]]), np.array([1.0]), np.array([2.0, -1.0]),
                   lo=np.array([math.nan, -TAU_MAX]), hi=np.full(2, TAU_MAX))
    assert res.mode == "brake"
    np.testing.assert_array_equal(res.tau, [2.0, -1.0])


def test_huge_but_finite_torques_are_not_faults() -> None:
    """The cheap test (a sum of squares) overflows at |x| > 1e154: the exact test then decides."""
    qp = SafetyQP(2, 0, TAU_MAX, 1e6)
    res = qp.solve(np.array([1e200, -1e200]), np.zeros((0, 2)), np.zeros(0), np.zeros(2))
    assert res.mode == "nominal"
    np.testing.assert_array_equal(res.tau, [TAU_MAX, -TAU_MAX])


# -- every filter variant's step and the controller's step --------------------------------------

VARIANTS = [dict(filter="ob-cbf"), dict(filter="ob-cbf", obcbf=dict(margins="fixed")),
            dict(filter="ob-cbf", obcbf=dict(margins="fixed", input_robust=True)),
            dict(filter="n-cbf"), dict(filter="r-cbf"), dict(filter="gp-cbf"), dict(filter="apf"), dict(filter="none")]


@functools.lru_cache(maxsize=None)
def spec_of(i: int) -> FollowerSpec:
    sc = load_scenario(CROSSING)
    keys = dict(VARIANTS[i])
    if "obcbf" in keys:  # the [safety.obcbf] keys, over the file's own
        keys["obcbf"] = msgspec.structs.replace(sc.safety.obcbf, **keys["obcbf"])
    sc = msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **keys))
    return follower_specs(sc, only=0)[0]


@st.composite
def step_args(draw: st.DrawFn) -> dict:
    """One bad step: each argument of the filter step possibly non-finite."""
    return dict(
        t=draw(st.one_of(st.floats(0.0, 20.0), st.sampled_from(BAD))),
        q=draw(vectors(2, 10.0)), dq=draw(vectors(2, 3.0)), tau_bar=draw(vectors(2, 100.0)),
        ob=ObstacleState(draw(vectors(2, 10.0)).reshape(1, 2), draw(vectors(2, 1.0)).reshape(1, 2),
                         draw(vectors(2, 1.0)).reshape(1, 2)),
        tau_prev=draw(vectors(2, 60.0)),
    )


GOOD = dict(t=0.02, q=np.array([6.0, 0.3]), dq=np.array([0.8, 0.0]), tau_bar=np.array([20.0, 1.0]),
            ob=ObstacleState(np.array([[8.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2))), tau_prev=np.zeros(2))


@pytest.mark.parametrize("variant", range(len(VARIANTS)), ids=[str(v) for v in VARIANTS])
@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(args=step_args())
def test_every_filter_step_output_is_finite(variant: int, args: dict) -> None:
    spec = spec_of(variant)
    filt = make_filter(spec)
    tau_max = spec.gains.tau_max
    out = filt.apply(args["t"], args["q"], args["dq"], args["tau_bar"], args["ob"], args["tau_prev"])
    assert in_box(out.tau, tau_max), (VARIANTS[variant], args, out)
    if not np.all(np.isfinite(args["tau_bar"])):
        assert out.mode == "brake"
    # and the next, healthy step of the same filter (its observer/GP saw the bad one) is finite too
    out = filt.apply(GOOD["t"], GOOD["q"], GOOD["dq"], GOOD["tau_bar"], GOOD["ob"], out.tau)
    assert in_box(out.tau, tau_max), (VARIANTS[variant], args, out)


@pytest.mark.parametrize("variant", [0, 6, 7], ids=["ob-cbf", "apf", "none"])
@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(args=step_args(), nbr=vectors(6, 10.0))
def test_controller_step_output_is_finite(variant: int, args: dict, nbr: np.ndarray) -> None:
    """The controller's own step (observer, adaptive law, filter) on a bad measurement, bad obstacle
    states and a bad neighbour sample, then two healthy ticks: the torque is always finite and in
    the box.  An infinite measurement is left out here: the plants' regressor takes ``math.cos(q)``,
    which raises on +-inf, and no such q reaches a controller (the codec rejects non-finite
    messages, ``nonfinite``; the world does not integrate a non-finite state, world.core)."""
    spec = spec_of(variant)
    ctrl = FollowerController(spec)
    sender = spec.neighbors[0]
    inbox = [NeighborState(sender, 0, nbr[:2], nbr[2:4], nbr[4:])]
    q, dq = (np.where(np.isinf(v), math.nan, v) for v in (args["q"], args["dq"]))
    out = ctrl.step(0, q, dq, inbox, args["ob"])
    assert in_box(out.tau, spec.gains.tau_max), (args, out)
    for k in (1, 2):
        out = ctrl.step(k, GOOD["q"], GOOD["dq"], [], GOOD["ob"])
        assert in_box(out.tau, spec.gains.tau_max), (args, out)
