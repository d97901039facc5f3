"""The scalar fast paths of d = 2 against the reference numpy paths (Hypothesis, 1e-12).

* ``model.regress2`` against ``model.regressor`` (Y theta and Y^T e);
* ``FollowerController._step2`` against the reference ``step`` (the law (6)-(12));
* ``agent.safety.obcbf_fast.certify_nominal`` against ``ObCbfFilter._solve_derived`` (the filter's
  common step): same torque, s_k, observer state, margins when it certifies; no state
  change when it does not, and then the reference's own certificate (the nominal rows with
  the vertex spare) fails too, up to a tie at the bound;
* a whole run of the paper scenario with and without the fast paths.
"""

from __future__ import annotations

import functools
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.law.controller import HISTORY, FollowerController
from agent.safety.obcbf import ObCbfFilter
from agent.safety.obcbf_fast import certify_nominal, fast_path_applies
from agent.setup import follower_specs
from agent.spec import NeighborState, ObstacleState
from corral.inproc import Swarm
from plant.models import Planar2, PointMass
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"
TOL = 1e-12

fl = st.floats(-50.0, 50.0, allow_nan=False)


def close(a: object, b: object) -> None:
    np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=TOL, atol=TOL)


@functools.cache
def paper(filt: str = "ob-cbf"):  # noqa: ANN201
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, filter=filt))


@functools.cache
def specs(filt: str) -> tuple:
    return tuple(follower_specs(paper(filt)))


@settings(max_examples=300, deadline=None)
@given(st.lists(fl, min_size=12, max_size=12), st.sampled_from(["planar2", "pointmass"]))
def test_regress2_is_the_regressor(v: list[float], kind: str) -> None:
    model = Planar2() if kind == "planar2" else PointMass()
    q, dq, x, y = (np.array(v[i:i + 2]) for i in (0, 2, 4, 6))
    theta, e = np.array(v[8:11]) / 10.0, np.array([v[11], v[0] - v[11]])
    Y = model.regressor(q, dq, x, y)
    got = model.regress2(float(q[1]), float(dq[0]), float(dq[1]), float(x[0]), float(x[1]), float(y[0]), float(y[1]),
                         theta.tolist(), float(e[0]), float(e[1]))
    close(got[:2], Y @ theta)
    close(got[2:], Y.T @ e)


def _reference_controller(spec) -> FollowerController:  # noqa: ANN001
    c = FollowerController(spec)
    c._law2 = None
    if isinstance(c.filter, ObCbfFilter):
        c.filter.fast = False
    return c


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 9), st.lists(fl, min_size=30, max_size=30), st.integers(0, 3 * HISTORY),
       st.lists(st.integers(0, 40), min_size=4, max_size=4))
def test_step2_is_the_reference_step(i: int, v: list[float], k: int, ages: list[int]) -> None:
    """Without a filter the step is the law alone: tau_bar, theta_hat, v_hat, the history row, stale."""
    spec = specs("none")[i]
    fast, ref = FollowerController(spec), _reference_controller(spec)
    assert fast._law2 is not None and ref._law2 is None
    rng = np.random.default_rng(abs(int(sum(v) * 1e6)) % 2**32)
    hist = rng.normal(scale=10.0, size=fast.hist.shape)
    theta = spec.theta_bounds[:, 0] + rng.random(3) * (spec.theta_bounds[:, 1] - spec.theta_bounds[:, 0])
    for c in (fast, ref):
        c.hist[:] = hist
        c.v_hat = np.array(v[4:6])
        c.theta_hat = theta.copy()
    inbox = [NeighborState(nid, k - 1 - ages[j % 4], np.array(v[6 + 6 * (j % 4):8 + 6 * (j % 4)]),
                           np.array(v[8 + 6 * (j % 4):10 + 6 * (j % 4)]), np.array(v[10 + 6 * (j % 4):12 + 6 * (j % 4)]))
             for j, nid in enumerate(spec.neighbors) if j < 3 or k % 2]
    nb = spec.geometry.n_barriers
    ob = ObstacleState(np.zeros((nb - spec.geometry.con_b.size, 2)), np.zeros((nb - spec.geometry.con_b.size, 2)),
                       np.zeros((nb - spec.geometry.con_b.size, 2)))
    q, dq = np.array(v[0:2]), np.array(v[2:4])
    a, b = fast.step(k, q, dq, inbox, ob), ref.step(k, q, dq, inbox, ob)
    close(a.tau_bar, b.tau_bar)
    close(a.tau, b.tau)
    assert a.stale == b.stale and a.mode == b.mode
    close(fast.theta_hat, ref.theta_hat)
    close(fast.v_hat, ref.v_hat)
    close(fast.hist[k % HISTORY], ref.hist[k % HISTORY])
    assert fast._nbr_seq == ref._nbr_seq
    close(fast._nbr, ref._nbr)


def _filter_pair(i: int) -> tuple[ObCbfFilter, ObCbfFilter]:
    spec = specs("ob-cbf")[i]
    a, b = FollowerController(spec).filter, FollowerController(spec).filter
    assert isinstance(a, ObCbfFilter) and isinstance(b, ObCbfFilter) and fast_path_applies(a)
    return a, b


# (obstacle offset, nominal torque, slew from the last torque, observer error) scales: close
# obstacles and large torques (mostly declined), far obstacles and the torques of a tracking
# follower (mostly certified), and between (ties near the bound)
SCALES = [(12.0, 70.0, 60.0, 5.0), (40.0, 5.0, 0.3, 0.2), (40.0, 20.0, 3.0, 0.2), (25.0, 10.0, 1.0, 0.5)]


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 9), st.lists(st.floats(-1.0, 1.0), min_size=33, max_size=33), st.floats(0.0, 600.0),
       st.sampled_from(SCALES))
def test_certify_nominal_is_the_reference_common_step(i: int, v: list[float], t: float,
                                                      scale: tuple[float, float, float, float]) -> None:
    fa, fb = _filter_pair(i)
    no = fa.spec.geometry.n_obstacles
    off, tau_s, slew, err = scale
    # followers anywhere in the arena, obstacles placed around them: some rows far, some binding
    q = np.array([60.0 + 40.0 * v[0], 60.0 + 40.0 * v[1]])
    dq = 3.0 * np.array(v[2:4])
    p = q[None, :] + off * np.array(v[4:4 + 2 * no]).reshape(no, 2)
    ob = ObstacleState(p, 0.5 * np.array(v[16:16 + 2 * no]).reshape(no, 2), 0.1 * np.array(v[4:4 + 2 * no]).reshape(no, 2))
    tau_bar = tau_s * np.array(v[28:30])
    tau_prev = np.clip(tau_bar, fa.lo, fa.hi) + slew * np.array(v[30:32])
    # the observer's state for an estimate Delta_hat = k1 psi - eta of size err
    psi = fb.nominal(q, dq, ob)[3].psi
    eta = fa.observer.k1 * psi - err * np.array((v * 2)[: fa.nb]) * v[32]
    for f in (fa, fb):
        f.observer.started = True
        f.observer.eta = eta.copy()
    out = certify_nominal(fa, q, dq, tau_bar, ob.p, ob.v, ob.a, tau_prev)
    minv, _, s, bt = fb.nominal(q, dq, ob)
    delta_hat, _ = fb.observer.estimate(bt.psi, t)
    ref = fb._solve_derived(q, dq, tau_bar, tau_prev, minv, bt, delta_hat, s, ob)
    tau_c = np.clip(tau_bar, fb.lo, fb.hi)
    rhs = np.minimum(bt.u, fb._kd * bt.sd + fb._kh * bt.s - fb._kJ) - fb.N - bt.f - delta_hat
    # the reference's own certificate (its fast path): the nominal rows with the vertex spare
    worst = float((bt.g @ tau_c - rhs).max()) + fb.W * float(np.abs(tau_c - tau_prev).max())
    tie = 1e-9 * (1.0 + float(np.abs(rhs).max()))
    if out is None:
        np.testing.assert_array_equal(fa.observer.eta, eta)  # nothing committed
        # declined only where the reference's certificate fails too (up to a tie at the bound); the
        # reference may still return the clipped torque as "nominal" when the exact vertex rows hold
        # (the spare is a bound on them, qp.SafetyQP.solve checks them exactly)
        assert not worst < -tie  # (a NaN row, a follower on an obstacle's centre, declines too)
        return
    assert worst <= tie
    assert ref.mode == "nominal" and out.mode == "nominal" and out.qp_ns == 0
    close(out.tau, ref.tau)
    close(out.s, ref.s)
    close(fa.observer.eta, fb.observer.eta)
    close(fa.last_margin, fb.last_margin)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 9), st.lists(st.floats(-1.0, 1.0), min_size=32, max_size=32),
       st.sampled_from([-0.3, -1e-3, 1e-3, 0.3]))
def test_certify_nominal_decides_at_the_bound(i: int, v: list[float], target: float) -> None:
    """Every row's excess shifted (through the observer's estimate) so the certificate is ``target``."""
    fa, fb = _filter_pair(i)
    no = fa.spec.geometry.n_obstacles
    q = np.array([60.0 + 40.0 * v[0], 60.0 + 40.0 * v[1]])
    dq = 2.0 * np.array(v[2:4])
    p = q[None, :] + 30.0 * np.array(v[4:4 + 2 * no]).reshape(no, 2)
    ob = ObstacleState(p, 0.5 * np.array(v[16:16 + 2 * no]).reshape(no, 2), np.zeros((no, 2)))
    tau_bar = 20.0 * np.array(v[28:30])
    tau_prev = np.clip(tau_bar, fa.lo, fa.hi) + np.array(v[30:32])
    _, _, _, bt = fb.nominal(q, dq, ob)
    if not np.isfinite(bt.g).all():
        return  # a follower on a centre: the NaN row test's case
    tau_c = np.clip(tau_bar, fb.lo, fb.hi)
    k1 = fa.observer.k1
    # excess_k = g tau_c - (min(u, u_T) - N - f - Delta_hat_k), Delta_hat = k1 psi - eta (eq. 53),
    # written out here: with eta = k1 psi the estimate is 0
    rhs0 = np.minimum(bt.u, fb._kd * bt.sd + fb._kh * bt.s - fb._kJ) - fb.N - bt.f
    worst0 = float((bt.g @ tau_c - rhs0).max()) + fb.W * float(np.abs(tau_c - tau_prev).max())
    eta = k1 * bt.psi + (worst0 - target)  # Delta_hat = target - worst0 on every row
    fa.observer.started = True
    fa.observer.eta = eta.copy()
    out = certify_nominal(fa, q, dq, tau_bar, ob.p, ob.v, ob.a, tau_prev)
    assert (out is not None) == (target < 0.0), (worst0, target)
    if out is not None:
        close(out.tau, tau_c)


def test_certify_nominal_leaves_a_nan_row_to_the_reference() -> None:
    fa, _ = _filter_pair(0)
    fa.observer.started = True
    q = np.array([30.0, 40.0])
    no = fa.spec.geometry.n_obstacles
    p = np.tile(q, (no, 1))  # every centre at the follower: the normals are undefined
    assert certify_nominal(fa, q, np.zeros(2), np.zeros(2), p, np.zeros_like(p), np.zeros_like(p), np.zeros(2)) is None
    assert certify_nominal(fa, q, np.zeros(2), np.array([np.nan, 0.0]), p + 50.0, np.zeros_like(p), np.zeros_like(p),
                           np.zeros(2)) is None


def _run(fast: bool, seconds: float) -> Swarm:
    sc = paper()
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=seconds))
    sw = Swarm(sc, record_every=10**9)
    if not fast:
        for c in sw.controllers:
            c._law2 = None
            c.filter.fast = False
    for _ in range(int(round(seconds / sc.run.control_period_s))):
        sw.step()
    return sw


@pytest.mark.slow
def test_a_run_with_the_fast_paths_is_the_reference_run() -> None:
    a, b = _run(True, 12.0), _run(False, 12.0)
    assert a.metrics.modes == b.metrics.modes and a.metrics.modes["qp"] > 0  # both paths were exercised
    np.testing.assert_allclose(a.world.q, b.world.q, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.world.dq, b.world.dq, rtol=1e-9, atol=1e-9)
    for ca, cb in zip(a.controllers, b.controllers):
        np.testing.assert_allclose(ca.state_vector(), cb.state_vector(), rtol=1e-9, atol=1e-9)
