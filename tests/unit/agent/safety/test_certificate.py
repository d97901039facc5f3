"""agent.safety.certificate: the three verdicts, each from a scenario built to give it, and the exact
inverse-inertia bound against a dense sweep."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agent.safety.certificate import certify_scenario, inverse_inertia_max
from plant.models import make_model
from wire.scenario import loads_scenario

BASE = """
name = "cert"
[run]
duration_s = 30.0
control_period_s = 0.02
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
param_bounds = [[0.9, 1.1], [-0.05, 0.05], [-0.05, 0.05]]
[control]
sigma = 0.5
lambda = 0.5
K = 5.0
Xi = 0.05
tau_max = 30.0
{safety}
[[leader]]
id = 11
position = ["0.2*t", "0"]
[[follower]]
id = 1
q0 = {q0}
[[delay_class]]
edges = [[11, 1]]
delay_s = "0.1"
[[obstacle]]
id = 1
position = ["{ob_x}", "8"]
radius = 2.0
"""


def _sc(q0: str = "[0.0, 0.0]", ob_x: str = "10", safety: str = "") -> object:
    return loads_scenario(BASE.format(q0=q0, ob_x=ob_x, safety=safety))


def test_a_clear_start_is_valid() -> None:
    cert = certify_scenario(_sc())
    assert cert.verdict == "valid", cert.reason
    assert cert.rho > 0.0 and all(t.ok for t in cert.tubes)
    assert cert.starts and all(s.ok and s.min_clearance is not None and s.min_clearance > 0 for s in cert.starts)


def test_a_start_inside_an_obstacle_is_impossible() -> None:
    cert = certify_scenario(_sc(q0="[10.0, 8.5]"))
    assert cert.verdict == "impossible"
    assert "starts inside" in cert.reason and "follower 1" in cert.reason


def test_a_reference_too_fast_for_the_torque_is_unknown() -> None:
    """A reference bound the actuator cannot track: the tube is not certified, the check says why."""
    cert = certify_scenario(_sc(safety="[safety.reference]\nv_max = 500.0\na_max = 5000.0"))
    assert cert.verdict == "unknown"
    assert "tube not certified" in cert.reason


def test_a_start_within_the_tube_of_an_obstacle_is_not_valid() -> None:
    """Start just outside the disc: the inflated barrier covers the start, no verified first plan."""
    cert = certify_scenario(_sc(q0="[10.0, 5.99]"))
    assert cert.verdict in ("unknown", "impossible")
    assert cert.verdict != "valid"


@pytest.mark.parametrize("box", [
    [[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]],
    [[1.0, 1.2], [0.05, 0.1], [0.3, 0.4]],
])
def test_inverse_inertia_max_is_the_sup_of_a_dense_sweep(box: list[list[float]]) -> None:
    model = make_model("planar2")
    b = np.asarray(box, float)
    exact = inverse_inertia_max(model, b)
    dense = 0.0
    for theta in itertools.product(*(np.linspace(lo, hi, 5) for lo, hi in box)):
        for q2 in np.linspace(0.0, 2.0 * math.pi, 73):
            dense = max(dense, float(np.linalg.eigvalsh(np.linalg.inv(model.M(np.array([0.0, q2]), np.array(theta))))[-1]))
    assert dense <= exact * (1 + 1e-12)
    assert dense >= exact * (1 - 1e-9)  # attained at a vertex and q2 in {0, pi}, both on the sweep
