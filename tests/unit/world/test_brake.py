"""world.brake: the safe behaviour's torque slows the plant along its velocity, within its bound.

Checked on the true plant (world.core.World's integrator): a follower sliding along ob1 is not
turned into it by one braked period (the joint damper, the control, turns it in at about the
speed seen in the realtime run), the kinetic energy never grows, and the path the brake lets any
plant of the box cover is within :meth:`Brake.stopping_distance`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.brake import Brake
from world.core import World

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def paper():
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    return sc, Brake(sc)


def _one_period(sc, q, dq, tau, theta=None):  # noqa: ANN001, ANN202
    w = World(sc)
    if theta is not None:
        w.theta[0] = theta
    w.q[0], w.dq[0] = q, dq
    taus = np.zeros_like(w.q)
    taus[0] = tau
    w.advance(taus)
    return w.q[0].copy(), w.dq[0].copy()


def test_a_braked_period_does_not_turn_a_follower_into_the_obstacle_it_slides_along(paper) -> None:
    sc, brake = paper
    assert brake.inertial
    # follower 10 of a realtime run at tick 4004, 0.085 from ob1 and moving along it (normal speed 0)
    p1 = np.array([23.5, 76.5])
    q, dq = np.array([19.9758, 78.5665]), np.array([0.173, 0.295])
    n = (q - p1) / np.linalg.norm(q - p1)
    assert abs(n @ dq) < 0.01
    joint = np.clip(-sc.control.K * dq, -sc.control.tau_max, sc.control.tau_max)
    q_j, dq_j = _one_period(sc, q, dq, joint)
    q_b, dq_b = _one_period(sc, q, dq, brake.torque(q, dq))
    n_j, n_b = (q_j - p1) / np.linalg.norm(q_j - p1), (q_b - p1) / np.linalg.norm(q_b - p1)
    assert n_j @ dq_j < -0.08  # the control: the joint damper turns it in (the run: -0.116)
    # the box centre's inertia is not the true one: the damper alone turns it too, a quarter as much at most
    assert 0.25 * (n_j @ dq_j) < n_b @ dq_b < -0.01
    turn = np.degrees(np.arccos(dq_b @ dq / np.linalg.norm(dq_b) / np.linalg.norm(dq)))
    turn_j = np.degrees(np.arccos(dq_j @ dq / np.linalg.norm(dq_j) / np.linalg.norm(dq)))
    assert turn < 0.25 * turn_j and np.linalg.norm(dq_b) < np.linalg.norm(dq)
    # with the obstacles (what the world passes), the barrier rows: no approach from none
    ob = World(sc).obstacles.at_tick(4004)
    tau = brake.torque(q, dq, ob)
    q_r, dq_r = _one_period(sc, q, dq, tau)
    n_r = (q_r - p1) / np.linalg.norm(q_r - p1)
    assert n_r @ dq_r > -1e-3 and np.linalg.norm(dq_r) < np.linalg.norm(dq)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_near_a_barrier_the_approach_decays_like_a_damper_for_every_vertex(paper, data) -> None:
    """h'' >= -K h' for every vertex plant of the box (what the rows state), from states near an obstacle."""
    from plant.barriers import distance_terms, geometry_of

    sc, brake = paper
    geom = geometry_of(sc)
    ob = World(sc).obstacles.at_tick(data.draw(st.integers(0, 40000)))
    j = data.draw(st.integers(0, len(sc.obstacle) - 1))
    ang = data.draw(st.floats(0, 2 * np.pi))
    q = ob[0][j] + (sc.obstacle[j].radius + data.draw(st.floats(0.001, 0.3))) * np.array([np.cos(ang), np.sin(ang)])
    heading = data.draw(st.floats(0, 2 * np.pi))
    dq = data.draw(st.floats(0.0, 2.0)) * np.array([np.cos(heading), np.sin(heading)])
    tau = brake.torque(q, dq, ob)
    assert np.abs(tau).max() <= sc.control.tau_max + 1e-9
    h, hd, alpha, n = distance_terms(q, dq, *ob, geom)
    near = h <= brake.stopping_distance(float(np.linalg.norm(dq))) + np.maximum(-hd, 0.0) / sc.control.K
    if not near.any():  # out of every barrier's reach: the damper alone
        np.testing.assert_array_equal(tau, brake.damper(q, dq))
        return
    if brake.unkept:  # the box's torque could not keep every row: nothing is claimed for this state
        brake.unkept = 0
        return
    for theta in brake.vertices:
        ddq = brake.model.accel_batch(q[None], dq[None], tau[None], theta[None])[0]
        hdd = alpha + n @ ddq
        assert (hdd[near] >= -sc.control.K * hd[near] - 1e-6 * (1 + np.abs(hd[near]))).all()


def _theta_in_box(data, sc) -> np.ndarray:  # noqa: ANN001
    box = np.asarray(sc.model.param_bounds, dtype=float)
    return np.array([data.draw(st.floats(lo, hi)) for lo, hi in box])


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_the_brake_stops_any_plant_of_the_box_within_its_bound(paper, data) -> None:
    sc, brake = paper
    theta = _theta_in_box(data, sc)
    q = np.array([data.draw(st.floats(0, 100)), data.draw(st.floats(0, 2 * np.pi))])
    ang = data.draw(st.floats(0, 2 * np.pi))
    speed = data.draw(st.sampled_from([0.05, 0.3, 1.0, 5.0, 25.0]))
    dq = speed * np.array([np.cos(ang), np.sin(ang)])
    bound = brake.stopping_distance(speed)
    w = World(sc)
    w.theta[0] = theta
    w.q[0], w.dq[0] = q, dq
    path, energy = 0.0, []
    for _ in range(int(8.0 / w.dt)):
        M = brake.model.M(w.q[0], theta)
        energy.append(0.5 * float(w.dq[0] @ M @ w.dq[0]))
        q_prev = w.q[0].copy()
        taus = np.zeros_like(w.q)
        taus[0] = brake.torque(w.q[0], w.dq[0])
        w.advance(taus)
        path += float(np.linalg.norm(w.q[0] - q_prev))
        if np.linalg.norm(w.dq[0]) < 1e-9:
            break
    assert np.linalg.norm(w.dq[0]) < 1e-3 * speed  # it did stop (so the path is the whole one)
    assert path <= bound
    assert all(b <= a * (1 + 1e-9) + 1e-15 for a, b in zip(energy, energy[1:]))  # E' = -sigma K dq' Mhat dq <= 0


def test_the_bound_is_not_vacuous(paper) -> None:
    """Within an order of magnitude of what the true plant covers (braking is not assumed to take forever)."""
    sc, brake = paper
    q, dq = np.array([40.0, 1.0]), np.array([0.3, 0.1])
    w = World(sc)
    w.q[0], w.dq[0] = q, dq
    path = 0.0
    for _ in range(400):
        q_prev = w.q[0].copy()
        taus = np.zeros_like(w.q)
        taus[0] = brake.torque(w.q[0], w.dq[0])
        w.advance(taus)
        path += float(np.linalg.norm(w.q[0] - q_prev))
    assert path < brake.stopping_distance(float(np.linalg.norm(dq))) < 20 * path


def test_the_joint_damper_fallback_bound_covers_a_point_mass_closed_form() -> None:
    """Where the box centre's inertia is unusable the brake is the joint damper: for a point mass of mass m
    below saturation dq(t) = dq0 e^{-K t / m}, so it covers exactly m |dq0| / K; the bound must not be less."""
    from corral.generate import generate_toml
    from wire.scenario import loads_scenario

    sc = loads_scenario(generate_toml(1, 60.0), "gen-0001")
    assert sc.model.kind == "pointmass"
    brake = Brake(sc)
    brake.inertial = False
    m_hi = max(hi for hi in np.asarray(sc.model.param_bounds, dtype=float)[0])
    for speed in (0.1, 1.0, 0.5 * sc.control.tau_max / sc.control.K):
        assert brake.stopping_distance(speed) >= m_hi * speed / sc.control.K * (1 - 1e-12)
        assert brake.stopping_distance(speed) <= 1.5 * m_hi * speed / sc.control.K  # and not vacuous
