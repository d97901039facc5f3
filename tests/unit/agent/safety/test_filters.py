"""Filter variants behind one interface, and the derived OB-CBF rows against independent computations."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from agent.law.controller import FollowerController
from agent.safety.filters import FILTERS, ApfFilter, GpCbfFilter, NCbfFilter, NoFilter, RCbfFilter, make_filter
from agent.safety.obcbf import ObCbfFilter
from agent.setup import follower_specs
from corral.inproc import run_inproc
from plant.models import make_model
from wire.scenario import load_scenario

CROSSING = Path(__file__).resolve().parents[3] / "data" / "crossing.toml"
from agent.safety.obcbf import GRID_POINTS as POINTS


def crossing(**safety: object):
    sc = load_scenario(CROSSING)
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety)) if safety else sc


@pytest.mark.parametrize("name, cls", [("ob-cbf", ObCbfFilter), ("n-cbf", NCbfFilter), ("r-cbf", RCbfFilter),
                                       ("gp-cbf", GpCbfFilter), ("apf", ApfFilter), ("none", NoFilter)])
def test_registry_builds_the_variant_once(name: str, cls: type) -> None:
    spec = follower_specs(crossing(filter=name))[0]
    assert type(spec.safety) is FILTERS[name][0]
    ctrl = FollowerController(spec)
    assert type(ctrl.filter) is cls
    # the QP variants own a QP, the others none
    assert (ctrl.qp is not None) == (name not in ("apf", "none"))


def test_a_mismatched_parameter_struct_is_refused() -> None:
    import dataclasses

    spec = follower_specs(crossing(filter="n-cbf"))[0]
    bad = dataclasses.replace(spec, safety=dataclasses.replace(spec.safety, name="apf"))  # n-cbf struct named apf
    with pytest.raises(TypeError):
        make_filter(bad)


def test_step_output_has_no_clock() -> None:
    """The pure step reads no clock: two controllers on the same inputs give identical outputs."""
    spec = follower_specs(crossing())[0]
    a, b = FollowerController(spec), FollowerController(spec)
    from agent.spec import ObstacleState

    ob = ObstacleState(np.array([[8.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)))
    q, dq = np.array([6.0, 0.1]), np.array([0.5, 0.0])
    oa, ob_ = a.step(0, q, dq, [], ob), b.step(0, q, dq, [], ob)
    assert np.array_equal(oa.tau, ob_.tau) and oa.mode == ob_.mode
    assert not hasattr(oa, "__dataclass_fields__") or "step_ns" not in oa.__dataclass_fields__


def test_vertex_rows_hold_for_interior_models() -> None:
    """The QP's torque under the vertex rows (agent.safety.obcbf.vertex_rows) keeps the row of random
    interior models of the box too, each computed independently with M(theta)^-1."""
    from agent.safety.obcbf import vertex_rows
    from agent.safety.uncertainty import parameter_grid
    from plant.qp import SafetyQP

    model = make_model("planar2")
    box = np.array([[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]])
    verts = parameter_grid(box, POINTS)
    nom = np.array([1.0, 0.1, 0.5])
    rng = np.random.default_rng(11)
    qp = SafetyQP(2, 2 * len(verts), tau_max=60.0, slack_penalty=1e6)
    worst, solved = -np.inf, 0
    for _ in range(200):
        q = np.array([0.0, rng.uniform(0, 2 * np.pi)])
        c = rng.normal(size=(2, 2))
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        minv_nom = np.linalg.inv(model.M(q, nom))
        minv_v = np.stack([np.linalg.inv(model.M(q, v)) for v in verts])
        g = c @ minv_nom
        tau_prev = rng.uniform(-3, 3, 2)
        rhs = g @ tau_prev + rng.uniform(-2.0, 0.5, 2)  # the last torque may violate the rows
        G, h = vertex_rows(c, g, minv_nom, minv_v, rhs, tau_prev)
        res = qp.solve(rng.uniform(-20, 20, 2), G, h, np.zeros(2))
        if res.mode != "qp":
            continue
        solved += 1
        for _ in range(20):
            th = box[:, 0] + rng.random(3) * (box[:, 1] - box[:, 0])
            e = c @ (np.linalg.inv(model.M(q, th)) - minv_nom)
            worst = max(worst, float((g @ res.tau + e @ (res.tau - tau_prev) - rhs).max()))
    assert solved > 50
    assert worst <= 1e-6


def test_derived_margins_are_the_default_and_keep_the_crossing_safe() -> None:
    """Fast closed loop: the default (derived) filter on the crossing scenario; margins = fixed is the paper's N(t)."""
    spec = follower_specs(crossing())[0]
    assert spec.safety.derived is not None and spec.safety.k1 == pytest.approx(1.0 / spec.dt)
    sc = crossing()
    fixed = follower_specs(crossing(obcbf=msgspec.structs.replace(sc.safety.obcbf, margins="fixed")))[0]
    assert fixed.safety.derived is None and fixed.safety.k1 == 5.0
    s = run_inproc(crossing()).summary
    assert s["violations"] == 0 and s["min_s"]["overall"] > 0.1
    assert s["qp"]["fallbacks"] == 0


def test_one_followers_spec_is_its_entry_of_all_specs() -> None:
    """``follower_specs(sc, only=i)`` (what an agent process builds) is entry i of the full list."""
    from agent.setup import follower_specs

    sc = load_scenario(CROSSING)
    full = follower_specs(sc)
    for i in range(len(sc.follower)):
        (one,) = follower_specs(sc, only=i)
        assert one.agent_id == full[i].agent_id and np.array_equal(one.theta0, full[i].theta0)
        assert one.neighbors == full[i].neighbors and repr(one.safety) == repr(full[i].safety)
