"""agent.law.reference_controller: the target layer on virtual states and the step's composition.

The containment target is computed here independently: the Laplacian of the delay-class edges
built by hand, ``-L1^-1 L2 q_L`` solved with numpy.  The planner is a fake (injected through the
spec, as the setup injects the real one), so these tests see only the target layer and the tracker."""

from __future__ import annotations

import numpy as np
import pytest

from agent.law.reference_controller import ReferenceController, ReferenceParams
from agent.safety.tube import TrackingGains
from agent.spec import FollowerSpec, Gains, NeighborState, ObstacleState
from plant.barriers import geometry_of
from plant.models import make_model
from wire.scenario import loads_scenario

SCENARIO = """
name = "ref-target"
[run]
duration_s = 60.0
control_period_s = 0.02
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
param_bounds = [[0.8, 1.2], [-0.1, 0.1], [-0.1, 0.1]]
[control]
sigma = 0.5
lambda = 0.5
K = 5.0
Xi = 0.05
tau_max = 50.0
[[leader]]
id = 11
position = ["0", "0"]
[[leader]]
id = 12
position = ["6", "0"]
[[leader]]
id = 13
position = ["0", "6"]
[[follower]]
id = 1
q0 = [10.0, 10.0]
[[follower]]
id = 2
q0 = [-5.0, 3.0]
[[follower]]
id = 3
q0 = [2.0, -8.0]
[[delay_class]]
edges = [[11, 1], [12, 2], [13, 3], [1, 2], [2, 3], [3, 1]]
delay_s = "0.1"
"""


class FakePlanner:
    """The reference sits on the target: what the planner would do with no barrier near."""

    commits = 0
    rejections = 0

    def initial_plan(self, q0: np.ndarray, t0: float = 0.0) -> tuple[bool, str]:
        return True, ""

    def step(self, t: float, target: np.ndarray, target_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return target.copy(), target_velocity.copy(), np.zeros_like(target)

    def state(self) -> np.ndarray:
        return np.zeros(0)


def _controllers():
    sc = loads_scenario(SCENARIO)
    model = make_model("pointmass")
    box = np.asarray(sc.model.param_bounds, float)
    inn: dict[int, list[int]] = {f.id: [] for f in sc.follower}
    for src, dst in sc.delay_class[0].edges:
        inn[dst].append(src)
    params = ReferenceParams(gains=TrackingGains(k=5.0, lam=2.0, Xi=0.05), rho=0.1, planner=FakePlanner,
                             theta_c=box.mean(axis=1))
    ctrls = []
    for fo in sc.follower:
        spec = FollowerSpec(agent_id=fo.id, model=model, theta0=np.array(sc.model.nominal_params), theta_bounds=box,
                            neighbors=tuple(sorted(inn[fo.id])), leader_ids=frozenset(sc.leader_ids),
                            gains=Gains(sigma=0.5, lam=0.5, K=5.0, Xi=0.05, tau_max=50.0), safety=params,
                            geometry=geometry_of(sc), dt=0.02, v0=np.zeros(2))
        ctrls.append(ReferenceController(spec))
    return sc, ctrls, inn


def _run(ticks: int, measured: dict[int, np.ndarray] | None = None) -> tuple[list[ReferenceController], list[np.ndarray]]:
    """Lockstep with a constant 0.1 s (5-tick) delay on every edge; ``measured`` overrides a
    follower's measured position from tick 1 on (a follower held away by an obstacle)."""
    sc, ctrls, inn = _controllers()
    leaders = {11: np.array([0.0, 0.0]), 12: np.array([6.0, 0.0]), 13: np.array([0.0, 6.0])}
    q = {fo.id: np.array(fo.q0, float) for fo in sc.follower}
    sent: list[dict[int, NeighborState]] = []
    xs = []
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    for k in range(ticks):
        now: dict[int, NeighborState] = {}
        for c in ctrls:
            qi = measured.get(c.spec.agent_id, q[c.spec.agent_id]) if measured and k > 0 else q[c.spec.agent_id]
            pq, pdq, pv = c.published_state(qi, np.zeros(2))
            now[c.spec.agent_id] = NeighborState(c.spec.agent_id, k, pq.copy(), pdq.copy(), pv.copy())
        for lid, p in leaders.items():
            now[lid] = NeighborState(lid, k, p, np.zeros(2), np.zeros(2))
        sent.append(now)
        due = sent[k - 5] if k >= 5 else {}
        for c in ctrls:
            inbox = [due[n] for n in c.spec.neighbors if n in due]
            qi = measured.get(c.spec.agent_id, q[c.spec.agent_id]) if measured and k > 0 else q[c.spec.agent_id]
            c.step(k, qi, np.zeros(2), inbox, ob)
        xs.append(np.array([c.x for c in ctrls]))
    return ctrls, xs


def containment_target() -> np.ndarray:
    """-L1^-1 L2 q_L from the edges, by hand: follower rows of the graph Laplacian."""
    f = [1, 2, 3]
    lead = [11, 12, 13]
    edges = [(11, 1), (12, 2), (13, 3), (1, 2), (2, 3), (3, 1)]
    L1 = np.zeros((3, 3))
    L2 = np.zeros((3, 3))
    for src, dst in edges:
        i = f.index(dst)
        L1[i, i] += 1.0
        if src in f:
            L1[i, f.index(src)] -= 1.0
        else:
            L2[i, lead.index(src)] -= 1.0
    qL = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])
    return -np.linalg.solve(L1, L2 @ qL)


def test_virtual_states_converge_to_the_containment_target() -> None:
    _, xs = _run(3000)  # 60 s
    np.testing.assert_allclose(xs[-1], containment_target(), atol=1e-3)


def test_a_blocked_follower_does_not_drag_its_neighbours() -> None:
    """The paper's law couples followers through measured positions; on virtual states a follower
    held far away (an obstacle in its way) changes nobody's target, its own included."""
    _, free = _run(400)
    _, held = _run(400, measured={2: np.array([-40.0, 25.0])})
    np.testing.assert_array_equal(free[-1], held[-1])


def test_published_state_is_the_virtual_one() -> None:
    _, ctrls, _ = _controllers()
    q = np.array([10.0, 10.0])
    pq, _, _ = ctrls[0].published_state(q, np.zeros(2))
    np.testing.assert_array_equal(pq, q)  # before the first step: the start
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    ctrls[0].step(0, q, np.zeros(2), [NeighborState(11, 0, np.zeros(2), np.zeros(2), np.zeros(2))], ob)
    pq, pdq, _ = ctrls[0].published_state(q + 5.0, np.ones(2))
    np.testing.assert_array_equal(pq, ctrls[0].x)
    assert not np.allclose(pq, q + 5.0)


@pytest.mark.parametrize("tick", [0, 7])
def test_the_state_vector_holds_the_virtual_state(tick: int) -> None:
    ctrls, _ = _run(tick + 1)
    v = ctrls[0].state_vector()
    assert np.all(np.isfinite(v)) and v.size >= 2 + 3 + 4
    np.testing.assert_array_equal(v[5:7], ctrls[0].x)


def test_a_certified_swarm_stays_in_its_tube_and_clear() -> None:
    """Closed loop on a scenario `corral check` calls valid: at every tick every follower is within the
    certified rho of its reference, and every true clearance (at ticks and substeps) stays positive."""
    from pathlib import Path

    from agent.safety.certificate import certify_scenario
    from corral.inproc import Swarm
    from wire.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[3] / "data" / "reference.toml")
    cert = certify_scenario(sc)
    assert cert.verdict == "valid", cert.reason
    swarm = Swarm(sc, record_every=10**9)
    worst = 0.0
    for k in range(int(round(sc.run.duration_s / sc.run.control_period_s))):
        swarm.step()
        t = swarm.k * sc.run.control_period_s
        for i, c in enumerate(swarm.controllers):
            r, _, _ = c.planner.plan.sample(t)
            worst = max(worst, float(np.linalg.norm(swarm.world.q[i] - r)))
    assert worst <= cert.rho
    summary = swarm.metrics.summary()
    assert summary["violations"] == 0 and summary["min_s"]["overall"] > 0
