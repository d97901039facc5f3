"""Derived margins (agent/safety/margins.py) against independent computations, and the pre-run check."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agent.safety.checks import check_scenario
from agent.safety.margins import ModelBounds, Passage, ScenarioCheck, model_bounds
from plant.models import make_model
from plant.motion import obstacle_motion
from wire.scenario import load_scenario, loads_scenario
from wire.overrides import with_overrides

PAPER = "scenarios/paper.toml"


CROSSING = Path(__file__).resolve().parents[3] / "data" / "crossing.toml"


def _with(text: str, **repl: str) -> str:
    for old, new in repl.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_check_scenario_interface_on_paper() -> None:
    res = check_scenario(with_overrides(load_scenario(PAPER), filter="ob-cbf"))
    assert isinstance(res, ScenarioCheck)
    assert not res.impossible and res.reason == ""
    assert all(isinstance(p, Passage) for p in res.passages)
    assert all(math.isfinite(v) for v in res.margins.values())
    # the example, ob3 0.51 from q1 + q2 <= 184, is open with the derived margins
    assert not [p for p in res.passages if p.where.startswith("ob3 / q1+q2<=184")]
    assert 2 * res.margins["standoff_max_units"] < (184 - 81 - 94.5) / math.sqrt(2) - 5.5


def test_a_gap_narrower_than_the_standoffs_is_named_with_its_place() -> None:
    """An obstacle 0.01 from a half-plane: the gap is computed independently and reported."""
    text = _with(CROSSING.read_text(), **{'position = ["8", "0.0"]': 'position = ["12.49", "0.0"]'})
    res = check_scenario(loads_scenario(text))
    closed = [p for p in res.passages if p.where.startswith("rock / x<=14")]
    assert len(closed) == 1
    assert closed[0].gap == pytest.approx(14 - 12.49 - 1.5, abs=1e-9)
    assert closed[0].t_s is None  # static
    assert closed[0].where.endswith("at (14.0, 0.0)")  # midpoint of the gap, x = 12.49 + 1.5 + 0.005


def test_moving_obstacle_passage_has_the_time_of_the_narrowest_gap() -> None:
    # the rock moves toward the half-plane x <= 14 and is closest at t = 10 s (x = 12.45)
    text = _with(CROSSING.read_text(), **{'position = ["8", "0.0"]': 'position = ["12.45 - 0.01*(t - 10)**2", "0.0"]'})
    res = check_scenario(loads_scenario(text))
    closed = [p for p in res.passages if p.where.startswith("rock / x<=14")]
    assert len(closed) == 1 and closed[0].t_s == pytest.approx(10.0, abs=0.1)
    assert closed[0].gap == pytest.approx(14 - 12.45 - 1.5, abs=1e-4)


def test_a_start_inside_an_obstacle_is_impossible() -> None:
    text = _with(CROSSING.read_text(), **{'q0 = [0.0, 0.3]': 'q0 = [8.0, 0.3]'})
    res = check_scenario(loads_scenario(text))
    assert res.impossible and "follower 1 starts inside rock" in res.reason


def test_an_obstacle_faster_than_the_followers_is_impossible() -> None:
    # |a| = 2 * 200 = 400 units/s^2 >> tau_max / largest inertia of the box
    text = _with(CROSSING.read_text(), **{'position = ["8", "0.0"]': 'position = ["8 + 200*t**2", "0.0"]'})
    res = check_scenario(loads_scenario(text))
    assert res.impossible and "accelerates" in res.reason


def test_model_bounds_dominate_random_samples() -> None:
    """The grid sups bound |n.E tau| and |E| at random parameters, configurations and directions."""
    model = make_model("planar2")
    box = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
    nominal = np.array([[1.0, 0.1, 0.5]])
    mb = model_bounds(model, box, nominal)
    assert isinstance(mb, ModelBounds)
    rng = np.random.default_rng(3)
    worst_w = worst_e = 0.0
    for _ in range(3000):
        # interior points and vertices (M is affine in theta: the extremes of M^{-1} sit on the boundary)
        u = rng.random(3) if rng.random() < 0.5 else rng.integers(0, 2, 3).astype(float)
        th = box[:, 0] + u * (box[:, 1] - box[:, 0])
        q = np.array([0.0, rng.uniform(0, 2 * np.pi)])
        M = model.M(q, th)
        Mn = model.M(q, nominal[0])
        E = np.linalg.inv(M) - np.linalg.inv(Mn)
        a = rng.uniform(0, 2 * np.pi)
        n = np.array([math.cos(a), math.sin(a)])
        worst_w = max(worst_w, float(np.abs(n @ E).sum()))
        worst_e = max(worst_e, float(np.linalg.norm(E, 2)))
    assert worst_w <= mb.W * 1.02
    assert worst_e <= mb.E2 * 1.02
    # and the sup is not vacuous: the samples come close to it
    assert worst_w >= 0.8 * mb.W


def test_obstacle_motion_matches_closed_form() -> None:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    mo = obstacle_motion(sc)
    # ob6 = (0.1 t, 13 sin(0.01 t - 5) + 30): speed sqrt(0.01 + 0.13^2 cos^2) <= sqrt(0.01 + 0.0169)
    assert mo.speed[5] == pytest.approx(math.sqrt(0.01 + 0.13**2), rel=1e-3)
    # static obstacles do not move
    assert mo.speed[0] == 0.0 and mo.accel[0] == 0.0


def test_pointmass_bounds_match_closed_forms() -> None:
    """Point mass M = m I, G = (g1, g2): E = (1/m - 1/mbar) I, no Coriolis part."""
    model = make_model("pointmass")
    box = np.array([[0.8, 1.4], [-0.1, 0.1], [-0.1, 0.1]])
    nominal = np.array([[1.0, 0.0, 0.0]])
    mb = model_bounds(model, box, nominal)
    e = max(abs(1 / 0.8 - 1.0), abs(1 / 1.4 - 1.0))
    assert mb.E2 == pytest.approx(e)
    assert mb.W == pytest.approx(e * math.sqrt(2), rel=1e-3)  # |n|_1 <= sqrt 2 for unit n
    assert mb.minv_max == pytest.approx(1 / 0.8) and mb.minv_min == pytest.approx(1 / 1.4)
    assert mb.B2 == 0.0 and mb.dE2 == 0.0 and mb.dB3 == 0.0
    assert mb.B0 == pytest.approx(math.hypot(0.1, 0.1) / 0.8)  # |M^{-1} G - Mbar^{-1} Gbar|, Gbar = 0


def test_end_of_period_row_keeps_the_ecbf_condition_under_the_held_torque() -> None:
    """Double integrator against a half-plane (J = 0: h''' = 0 under a held acceleration).
    Any acceleration allowed by the row bound min(u, u_T) keeps h'' + a1 h' + a0 h >= 0 at the
    end of the period, computed from the exact trajectory; the sample row alone does not."""
    from agent.safety.margins import end_of_period_bound

    a1, a0, T = 2.0, 1.0, 0.1
    rng = np.random.default_rng(5)
    worst_derived, worst_sample = np.inf, np.inf
    for _ in range(2000):
        h, hd = rng.uniform(0.0, 2.0), rng.uniform(-2.0, 2.0)
        u = a1 * hd + a0 * h
        u_T = float(end_of_period_bound(np.array([hd]), np.array([h]), a1, a0, T, np.zeros(1))[0])
        for bound, rec in ((min(u, u_T), "derived"), (u, "sample")):
            hdd = -bound  # the most aggressive acceleration toward the wall the row allows (-h'' <= bound)
            h1, hd1 = h + hd * T + hdd * T * T / 2, hd + hdd * T  # exact under the held acceleration
            cond = hdd + a1 * hd1 + a0 * h1
            if rec == "derived":
                worst_derived = min(worst_derived, cond)
            else:
                worst_sample = min(worst_sample, cond)
    assert worst_derived >= -1e-12
    assert worst_sample < -1e-3


def test_speed_table_bounds_the_jerk_of_a_fast_pass_by_an_obstacle() -> None:
    """Point mass passing a disc at 1.5 units/s (5x the leaders' speed): the third derivative of the
    clearance along the exact trajectory, by finite differences, stays below the table's J for a speed
    at least the follower's, while the reference-motion J does not cover it."""
    from agent.safety.margins import row_margins, speed_table
    from corral.generate import generate_toml
    from plant.motion import leader_speed
    from plant.params import nominal_parameters, parameter_box

    sc = loads_scenario(generate_toml(15))
    assert sc.model.kind == "pointmass"
    theta = nominal_parameters(sc)[0]
    mb = model_bounds(make_model("pointmass"), parameter_box(sc, theta), theta[None])
    mo = obstacle_motion(sc)
    k = int(np.argmin(mo.speed))  # a static obstacle
    assert mo.speed[k] == 0.0
    r = sc.obstacle[k].radius
    speeds, _, J = speed_table(mb, sc, mo)
    ref = row_margins(mb, sc, mo)
    v = 1.5
    assert v > 4 * leader_speed(sc)
    i = int(np.searchsorted(speeds, v))
    assert speeds[i] >= v and J[i, k] > ref.J[k]
    # a tangential pass at clearance 0.05 with the reference acceleration across the path
    dt = 1e-3
    t = np.arange(-0.5, 0.5, dt)
    acc = ref.accel
    p = np.stack([v * t, (r + 0.05) + 0.5 * acc * t * t], axis=1)
    h = np.linalg.norm(p, axis=1) - r
    jerk = np.abs(np.diff(h, 3)) / dt ** 3
    assert jerk.max() <= J[i, k]
    assert jerk.max() > ref.J[k]
