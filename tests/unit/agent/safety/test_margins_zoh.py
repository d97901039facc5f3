"""The zero-order-hold parts of the derived margins, computed another way (issue 27).

* N, the deadbeat observer's error bound: rebuilt from the observer's error recursion
  (docs/safety.md, "The observer's error"): e_{k+1} = (1 - k1 T) e_k + (Delta_{k+1} - Delta_k) - k1 r_k,
  |Delta_{k+1} - Delta_k| <= T L at fixed torque, the ZOH residual |r_k| <= T^2/2 J, k1 = 1/T; with
  L from :func:`state_rate` at the reference motion the docstring of :func:`row_margins` states.
* the end-of-period bound u_T with J != 0: the exact trajectory of h under a held third derivative
  j in [-J, J] from every sampled state keeps h'' + a1 h' + a0 h >= 0 at the end of the period, and
  the bound without its J term does not.
"""

from __future__ import annotations

import numpy as np
import pytest

from agent.safety.margins import end_of_period_bound, model_bounds, row_margins, state_rate
from plant.models import make_model
from plant.motion import leader_accel, leader_speed, obstacle_motion
from plant.params import nominal_parameters, parameter_box
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = "scenarios/paper.toml"


@pytest.mark.parametrize("kind_box", ["paper", "default"])
def test_the_observer_bound_is_the_deadbeat_recursion_with_its_zoh_residual(kind_box: str) -> None:
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    if kind_box == "default":  # the same scenario without param_bounds: the default box
        import msgspec

        sc = msgspec.structs.replace(sc, model=msgspec.structs.replace(sc.model, param_bounds=None))
    nominals = nominal_parameters(sc)
    mb = model_bounds(make_model(sc.model.kind), parameter_box(sc), nominals[:1])  # one follower: cheaper
    mo = obstacle_motion(sc)
    rm = row_margins(mb, sc, mo)
    # the reference motion, from row_margins' docstring
    T = sc.run.control_period_s
    v = leader_speed(sc)
    dtau = sc.control.K * sc.control.sigma * v * T
    acc = leader_accel(sc) + mb.minv_max * dtau
    tau = acc / mb.minv_min + mb.C2 * v * v + mb.G0
    nc = len(sc.constraint)
    radii = np.array([ob.radius for ob in sc.obstacle] + [np.inf] * nc)
    rel = v + np.concatenate([mo.speed, np.zeros(nc)]) + T * acc
    turn = np.where(np.isfinite(radii), rel / np.where(np.isfinite(radii), radii, 1.0), 0.0)
    L = state_rate(mb, v + T * acc, tau, acc, turn)
    k1 = 1.0 / T
    e = np.full(radii.size, 1e6)  # any initial error: the deadbeat observer forgets it in one period
    for _ in range(3):
        e = abs(1.0 - k1 * T) * e + T * L + k1 * (0.5 * T * T * rm.J)
    assert np.allclose(rm.N, e, rtol=1e-12, atol=0.0)
    # the ZOH residual is a real share of N (issue 27: 23-33 % on the paper scenario)
    share = (rm.N - T * L) / rm.N
    assert share.max() > 0.2


def test_the_end_of_period_bound_holds_under_a_held_jerk() -> None:
    """h''' = j held over the period, |j| <= J: any -h'' up to min(u, u_T) keeps the ECBF condition at
    t + T on the exact cubic; the bound computed with J = 0 lets it go negative."""
    a1, a0, T = 2.0, 1.0, 0.05
    rng = np.random.default_rng(27)
    worst_j, worst_no_j = np.inf, np.inf
    for _ in range(3000):
        h, hd, J = rng.uniform(0.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(0.1, 20.0)
        u = a1 * hd + a0 * h
        for use_j in (True, False):
            u_T = float(end_of_period_bound(np.array([hd]), np.array([h]), a1, a0, T, np.array([J if use_j else 0.0]))[0])
            hdd = -min(u, u_T)  # the most aggressive acceleration toward the barrier the row allows
            for j in (-J, 0.0, J):
                h1 = h + hd * T + hdd * T * T / 2 + j * T ** 3 / 6
                hd1 = hd + hdd * T + j * T * T / 2
                hdd1 = hdd + j * T
                cond = hdd1 + a1 * hd1 + a0 * h1
                if use_j:
                    worst_j = min(worst_j, cond)
                else:
                    worst_no_j = min(worst_no_j, cond)
    assert worst_j >= -1e-9
    assert worst_no_j < -1e-3
