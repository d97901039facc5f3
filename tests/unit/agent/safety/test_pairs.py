"""Follower-follower rows (agent/safety/pairs.py), the loader's start check, and the pairs scenario."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agent.safety.pairs import PairStates, neighbour_discs, pair_distances
from corral.inproc import Swarm
from wire.scenario import ScenarioError, load_scenario, loads_scenario

PAIRS = "scenarios/pairs.toml"


def test_disc_is_inflated_by_the_delay() -> None:
    q = np.array([0.0, 0.0])
    st = PairStates(q=np.array([[3.0, 0.0]]), dq=np.array([[-1.0, 0.0]]), age_s=np.array([0.4]), known=np.array([True]))
    c, v = neighbour_discs(q, st, v_max=1.5, m=1, d=2)
    pred = np.array([3.0 - 0.4, 0.0])  # q_j + dq_j age
    # clearance to the centre minus 2 r = distance to the prediction minus 2 r minus 2 v_max age
    assert np.linalg.norm(q - c[0]) == pytest.approx(np.linalg.norm(q - pred) + 2 * 1.5 * 0.4)
    assert v[0] @ (q - pred) > 0 and np.linalg.norm(v[0]) == pytest.approx(1.5)  # toward q at v_max


def test_unknown_neighbours_are_out_of_reach() -> None:
    st = PairStates(q=np.zeros((1, 2)), dq=np.zeros((1, 2)), age_s=np.zeros(1), known=np.array([False]))
    c, _ = neighbour_discs(np.zeros(2), st, 1.0, 1, 2)
    assert np.all(c > 1e8)


def test_loader_rejects_starts_closer_than_two_radii() -> None:
    text = open(PAIRS).read().replace("q0 = [4.0, -4.0]", "q0 = [-3.2, -4.0]")  # 0.8 from follower 1
    with pytest.raises(ScenarioError, match=r"follower\[1\]\.q0: 0\.8 from follower 1.*2 \* safety.agent_radius = 1"):
        loads_scenario(text, "pairs.toml")
    loads_scenario(text.replace("agent_radius = 0.5", "agent_radius = 0.3"))  # 0.8 >= 0.6: fine


def _run(**safety: object) -> tuple[float, int, int]:
    sc = load_scenario(PAIRS)
    sc = msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety))
    sw = Swarm(sc, record_every=10**9)
    dmin, bad = math.inf, set()
    i, j = np.triu_indices(len(sc.follower), 1)
    for _ in range(int(round(sc.run.duration_s / sc.run.control_period_s))):
        sw.step()
        d = pair_distances(sw.world.q)
        dmin = min(dmin, float(d.min()))
        bad |= {(int(a), int(b)) for a, b in zip(i[d < 1.0], j[d < 1.0])}
    return dmin, len(bad), sw.metrics.summary()["violations"]


@pytest.mark.slow
def test_pairs_scenario_collides_without_and_not_with_the_rows() -> None:
    """Fast closed loop (60 s, 4 followers crossing): 2 r = 1.0."""
    dmin_off, bad_off, _ = _run(agent_radius=0.0)
    dmin_on, bad_on, viol_on = _run()
    assert bad_off > 0 and dmin_off < 1.0
    assert bad_on == 0 and dmin_on >= 1.0 and viol_on == 0
