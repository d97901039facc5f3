"""The control law (6)-(12) of one follower, checked against the equations written out here.

Independent of the controller's code: the expected torque uses M, C, G of the model
(Y theta = M x + C y + G, Property 3; the regressor's columns are the dynamics with a unit
parameter vector, since they are linear in theta), the couplings are summed by hand from
the messages, and the Euler steps of (6) and (12) are written out.  A closed loop under
persistent excitation then shows the estimate approaching the true parameters -- and moving
away from them when the sign of (12) is flipped.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agent.law.controller import FollowerController
from agent.setup import follower_specs
from agent.spec import NeighborState, ObstacleState
from plant.models import make_model
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"


def paper_unfiltered():
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, filter="none"))


def dynamics(model, q, dq, x, y, theta) -> np.ndarray:  # noqa: ANN001
    return model.M(q, theta) @ x + model.C(q, dq, theta) @ y + model.G(q, theta)


def regressor_by_columns(model, q, dq, x, y) -> np.ndarray:  # noqa: ANN001
    return np.column_stack([dynamics(model, q, dq, x, y, e) for e in np.eye(model.nparam)])


def no_obstacles(nb: int, d: int) -> ObstacleState:
    z = np.zeros((nb, d))
    return ObstacleState(z, z, z)


def test_one_step_is_equations_6_to_12() -> None:
    sc = paper_unfiltered()
    spec = follower_specs(sc)[0]
    spec = replace(spec, geometry=replace(spec.geometry, radii=np.zeros(0), con_a=np.zeros((0, 2)),
                                          con_b=np.zeros(0)))
    ctrl = FollowerController(spec)
    g, dt, model = spec.gains, spec.dt, spec.model
    rng = np.random.default_rng(7)
    d = model.dof
    # two steps: at k = 0 nothing has arrived; at k = 1 every in-neighbour's tick-0 sample has
    q0, dq0 = rng.normal(size=d), rng.normal(size=d)
    ctrl.step(0, q0, dq0, [], no_obstacles(0, d))
    v0 = ctrl.v_hat.copy()  # v_hat after step 0 (no neighbour heard: unchanged)
    theta0 = ctrl.theta_hat.copy()
    msgs = []
    for nid in spec.neighbors:
        nq, ndq, nv = rng.normal(size=d), rng.normal(size=d), rng.normal(size=d)
        if nid in spec.leader_ids:
            nv = ndq  # a leader's velocity is its observer value
        msgs.append(NeighborState(nid, 0, nq, ndq, nv))
    q1, dq1 = rng.normal(size=d), rng.normal(size=d)
    out = ctrl.step(1, q1, dq1, msgs, no_obstacles(0, d))

    # every sample was sent at tick 0: pair it with the follower's own state of tick 0 (q_i(t - T_ij))
    v_own0 = np.asarray(spec.v0, dtype=float)  # v_hat recorded at tick 0, before its update
    pos = sum(q0 - m.q for m in msgs)
    vel = sum(dq0 - m.dq for m in msgs)
    obs = sum(v_own0 - m.v for m in msgs)
    vdot = -g.lam * obs  # (6)
    zeta_d = v0 - g.sigma * pos  # (7)
    zeta_dd = vdot - g.sigma * vel  # (10)
    vartheta = dq1 - zeta_d  # (8)
    tau_bar = -g.K * vartheta + dynamics(model, q1, dq1, zeta_dd, zeta_d, theta0)  # (11)
    Y = regressor_by_columns(model, q1, dq1, zeta_dd, zeta_d)
    lo, hi = spec.theta_bounds[:, 0], spec.theta_bounds[:, 1]
    theta1 = np.clip(theta0 - dt * g.Xi * Y.T @ vartheta, lo, hi)  # (12), projected on the box

    assert np.allclose(out.tau_bar, tau_bar, rtol=1e-12, atol=1e-12)
    assert np.allclose(out.tau, np.clip(tau_bar, -g.tau_max, g.tau_max))
    assert np.allclose(ctrl.theta_hat, theta1, rtol=1e-12, atol=1e-15)
    assert np.allclose(ctrl.v_hat, v0 + dt * vdot, rtol=1e-12, atol=1e-15)
    assert not np.allclose(theta1, theta0)  # the step did move the estimate (the check is not vacuous)


def closed_loop_estimate_error(sign: float, seconds: float = 60.0) -> tuple[float, float]:
    """One follower tracking a persistently exciting leader on its true plant; returns the
    parameter error |theta_hat - theta| at the start and at the end.  ``sign = -1`` runs (12)
    with its sign flipped (by negating Xi, which multiplies the whole update)."""
    sc = paper_unfiltered()
    spec = follower_specs(sc)[0]
    spec = replace(spec, neighbors=(sc.leader_ids[0],),
                   geometry=replace(spec.geometry, radii=np.zeros(0), con_a=np.zeros((0, 2)), con_b=np.zeros(0)),
                   gains=replace(spec.gains, Xi=sign * 2.0, tau_max=1e6),
                   theta_bounds=np.array([[0.5, 2.5], [-0.5, 0.5], [0.05, 1.0]]))
    ctrl = FollowerController(spec)
    model = make_model(sc.model.kind)
    theta = np.asarray(sc.model.true_params, dtype=float)
    dt, lid = spec.dt, sc.leader_ids[0]
    q, dq = np.array([0.3, 0.5]), np.zeros(2)
    e0 = float(np.linalg.norm(ctrl.theta_hat - theta))
    for k in range(int(seconds / dt)):
        t = k * dt
        # leader path with two incommensurate frequencies per joint: persistent excitation
        lq = np.array([np.sin(0.9 * t) + 0.5 * np.sin(2.3 * t), np.cos(1.3 * t) + 0.4 * np.sin(3.1 * t)])
        ldq = np.array([0.9 * np.cos(0.9 * t) + 1.15 * np.cos(2.3 * t), -1.3 * np.sin(1.3 * t) + 1.24 * np.cos(3.1 * t)])
        out = ctrl.step(k, q, dq, [NeighborState(lid, k - 1, lq, ldq, ldq)] if k else [], no_obstacles(0, 2))
        for _ in range(4):  # the true plant, RK-free small steps (the law only needs a consistent plant)
            ddq = np.linalg.solve(model.M(q, theta), out.tau - model.C(q, dq, theta) @ dq - model.G(q, theta))
            q, dq = q + dt / 4 * dq, dq + dt / 4 * ddq
    return e0, float(np.linalg.norm(ctrl.theta_hat - theta))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_persistent_excitation_estimate_converges_and_a_flipped_sign_diverges(sign: float) -> None:
    e0, e1 = closed_loop_estimate_error(sign)
    if sign > 0:
        assert e1 < 0.5 * e0, (e0, e1)  # (12) learns the true parameters under excitation
    else:
        assert e1 > e0, (e0, e1)  # the flipped law moves away from them
