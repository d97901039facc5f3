"""The ECBF rows outside the ECBF's inner set: the kinematic bound h'' >= h'^2 / h (plant.barriers).

Checked against closed forms: the double integrator h'' = (least the row allows) started outside the
inner set h' + p h >= 0 follows h(0) exp(h'(0) t / h(0)) under the bound and stays positive, while
the plain ECBF's critically damped recovery h = (h0 + (h0' + p h0) t) e^{-p t} crosses zero at
t = h0 / -(h0' + p h0).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from wire.overrides import with_overrides
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from plant.barriers import ecbf_bound, ecbf_switch_rate

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"
rates = st.floats(0.05, 5.0)


@settings(max_examples=300, deadline=None)
@given(p=rates, p2=rates, h=st.floats(1e-3, 10.0), lam=st.floats(-5.0, 20.0))
def test_the_bound_is_the_ecbf_inside_the_set_tighter_outside_and_continuous(p: float, p2: float, h: float,
                                                                          lam: float) -> None:
    a1, a0 = p + p2, p * p2  # the ECBF polynomial x^2 - a1 x + a0 with roots p, p2
    p_in = ecbf_switch_rate(a1, a0)
    assert math.isclose(p_in, max(p, p2), rel_tol=1e-6, abs_tol=1e-9)
    hd = -lam * h
    u = float(ecbf_bound(np.array([hd]), np.array([h]), a1, a0)[0])
    u_ecbf = a1 * hd + a0 * h
    if abs(lam - p_in) <= 1e-9 * (1.0 + p_in):  # on the boundary (to rounding): either, they agree
        assert math.isclose(u, u_ecbf, rel_tol=1e-6, abs_tol=1e-8 * h * (1 + a1 * a1))
    elif lam < p_in:
        assert u == u_ecbf  # inside: the rows are the ECBF's, bit for bit
    else:
        assert u == -(hd * hd) / h and u <= u_ecbf + 1e-12 * (abs(u_ecbf) + 1.0)
    # continuity on the boundary h' = -p h: both bounds are -p^2 h there
    on = float(ecbf_bound(np.array([-p_in * h * (1 + 1e-12)]), np.array([h]), a1, a0)[0])
    assert math.isclose(on, a1 * (-p_in * h) + a0 * h, rel_tol=1e-6, abs_tol=1e-9 * h * (1 + a1 * a1))


def test_inside_an_obstacle_or_moving_away_the_rows_stay_the_ecbf() -> None:
    hd = np.array([-1.0, 0.5, -0.01])
    h = np.array([-0.2, 0.1, 1.0])  # inside; moving away; slow approach inside the set
    np.testing.assert_array_equal(ecbf_bound(hd, h, 2.0, 1.0), 2.0 * hd + h)


def _least_allowed(rule: str, a1: float, a0: float):  # noqa: ANN202 -- h'' = the row's lower bound
    def rhs(_t: float, x: np.ndarray) -> list[float]:
        h, hd = x
        u = ecbf_bound(np.array([hd]), np.array([h]), a1, a0)[0] if rule == "bound" else a1 * hd + a0 * h
        return [hd, -u]
    return rhs


def test_from_outside_the_set_the_bound_keeps_h_positive_and_the_ecbf_does_not() -> None:
    # paper.toml's alpha (2, 1): double root p = 1; the state of a follower after one braked period
    # near ob1 in a realtime run (h 0.0846, h' -0.116): outside the set, h' + p h = -0.031
    a1, a0, h0, hd0 = 2.0, 1.0, 0.0846, -0.116
    p = ecbf_switch_rate(a1, a0)
    assert p == 1.0 and hd0 + p * h0 < 0
    t_cross = h0 / -(hd0 + p * h0)  # (h0 + (hd0 + p h0) t) e^{-p t} = 0
    ts = np.linspace(0.0, 3.0 * t_cross, 2001)
    ecbf = solve_ivp(_least_allowed("ecbf", a1, a0), (0, ts[-1]), [h0, hd0], t_eval=ts, rtol=1e-10, atol=1e-13)
    closed = (h0 + (hd0 + p * h0) * ts) * np.exp(-p * ts)
    np.testing.assert_allclose(ecbf.y[0], closed, atol=1e-8)
    assert ecbf.y[0][ts > 1.01 * t_cross].max() < 0.0  # the control: the plain ECBF lets h cross zero, and stay below
    rec = solve_ivp(_least_allowed("bound", a1, a0), (0, ts[-1]), [h0, hd0], t_eval=ts, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(rec.y[0], h0 * np.exp(hd0 / h0 * ts), rtol=1e-6, atol=1e-12)
    assert rec.y[0].min() > 0.0


@settings(max_examples=60, deadline=None)
@given(p=rates, p2=rates, h0=st.floats(0.01, 5.0), excess=st.floats(0.01, 10.0))
def test_under_the_bound_the_approach_rate_never_grows(p: float, p2: float, h0: float, excess: float) -> None:
    """h'/h is non-decreasing while the kinematic bound holds, so h(t) >= h0 exp(h0' t / h0) > 0."""
    a1, a0 = p + p2, p * p2
    lam0 = ecbf_switch_rate(a1, a0) + excess
    hd0 = -lam0 * h0
    T = 3.0 / lam0
    sol = solve_ivp(_least_allowed("bound", a1, a0), (0, T), [h0, hd0], dense_output=True, rtol=1e-9, atol=1e-14 * h0)
    ts = np.linspace(0, T, 400)
    h, hd = sol.sol(ts)
    assert (h > 0).all()
    ratio = hd / h
    assert (np.diff(ratio) >= -1e-6 * lam0).all()
    assert (h >= h0 * np.exp(hd0 / h0 * ts) * (1 - 1e-6)).all()


def _braked_run(sc, every: int, world_brake: bool) -> float:  # noqa: ANN001
    """Smallest clearance of an in-process run in which every follower within 0.3 of a barrier gets, every
    ``every`` ticks, one period of the brake instead of its command (and is told, as the realtime world
    tells it through ``tau_held``): what an overloaded realtime run does to followers grazing ob1."""
    from corral.inproc import Swarm
    from plant.barriers import distance_terms, geometry_of
    from world.brake import Brake

    sw = Swarm(sc, record_every=100)
    w, geom = sw.world, geometry_of(sc)
    brake = Brake(sc)
    K, tau_max = sc.control.K, sc.control.tau_max
    advance, held = w.advance, {}

    def braking(taus: np.ndarray) -> None:
        held.clear()
        if sw.k % every == 0:
            ob = w.obstacles.at_tick(sw.k)
            taus = taus.copy()
            for i in range(len(taus)):
                if distance_terms(w.q[i], w.dq[i], *ob, geom)[0].min() < 0.3:
                    taus[i] = brake.damper(w.q[i], w.dq[i]) if world_brake else np.clip(-K * w.dq[i], -tau_max, tau_max)
                    held[i] = taus[i].copy()
        advance(taus)

    w.advance = braking  # type: ignore[method-assign]
    lowest = np.inf
    for _ in range(int(round(sc.run.duration_s / sc.run.control_period_s))):
        for i, tau in list(held.items()):
            sw.controllers[i].plant_held(tau)
        sw.step()
        ob = w.obstacles.at_tick(sw.k)
        lowest = min(lowest, min(float(distance_terms(w.q[i], w.dq[i], *ob, geom)[0].min()) for i in range(len(w.q))))
    return lowest


@pytest.mark.slow
@pytest.mark.parametrize("fixed", [True, False], ids=["brake-along-velocity+kinematic-rows", "control-joint-damper+ecbf"])
def test_followers_braked_every_few_periods_near_ob1_stay_out(fixed: bool, monkeypatch) -> None:  # noqa: ANN001
    import msgspec

    from agent.safety import obcbf_fast
    from plant import barriers
    from wire.scenario import load_scenario

    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=130.0))  # ob1: t = 47-120 s
    if not fixed:
        for mod in (barriers, obcbf_fast):
            monkeypatch.setattr(mod, "ecbf_switch_rate", lambda a1, a0: math.inf)
    lowest = _braked_run(sc, every=4, world_brake=fixed)
    if fixed:
        assert lowest > 0.0
    else:
        assert lowest < -0.1  # -1.23 on this host (-0.81 with the kinematic rows alone)
