"""An overloaded realtime run, in process: commands late at random, the world's stale-command rule.

Each follower's command for tick k misses its deadline with probability 0.7 (seeded).  The world then
does what ``WorldLoop.close_tick`` does with a stale command: it holds the previous one if
:class:`world.hold.HoldGuard` allows it, else it brakes (:class:`world.brake.Brake`, with the
obstacles).  The late command is the world's newest from the next tick on, and every follower is
told what drove its plant (``plant_held``, as ``TickMsg.tau_held`` tells it).  On paper.toml's
ob1 passage (t = 47-110 s) followers stay out.  The control is the joint damper as the
brake, its reach, and the plain ECBF rows: with it they go 1 unit deep (a realtime run at normal
scheduling with a CPU hog beside it and that control had 3 followers inside ob1).
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agent.safety import obcbf_fast
from plant import barriers
from corral.inproc import Swarm
from plant.barriers import distance_terms, geometry_of
from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.brake import Brake
from world.hold import HoldGuard

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def late_command_run(sc, p_late: float, fixed: bool, seed: int = 0) -> float:  # noqa: ANN001
    """Smallest clearance of any follower over the run (see the module docstring)."""
    geom = geometry_of(sc)
    brake = Brake(sc)
    if not fixed:
        brake.inertial = False  # the joint damper, and the hold guard's joint-damper reach
    guard = HoldGuard(sc, geom, brake)
    K, tau_max = sc.control.K, sc.control.tau_max
    sw = Swarm(sc, record_every=100)
    w = sw.world
    rng = np.random.default_rng(seed)
    newest = np.zeros_like(w.q)  # the newest command the world has from each follower
    applied: dict[int, np.ndarray] = {}
    advance = w.advance

    def stale_rule(taus: np.ndarray) -> None:
        ob = w.obstacles.at_tick(sw.k)
        out = taus.copy()
        late = rng.random(len(taus)) < p_late
        for i in np.nonzero(late)[0]:
            if guard.may_hold(w.q[i], w.dq[i], ob, newest[i]):
                out[i] = newest[i]
            else:
                out[i] = brake.torque(w.q[i], w.dq[i], ob) if fixed else np.clip(-K * w.dq[i], -tau_max, tau_max)
        newest[:] = taus  # a late command arrives after its tick: the world's newest from then on
        applied.clear()
        applied.update({i: out[i].copy() for i in range(len(out))})
        advance(out)

    w.advance = stale_rule  # type: ignore[method-assign]
    lowest = math.inf
    for _ in range(round(sc.run.duration_s / sc.run.control_period_s)):
        for i, tau in applied.items():
            sw.controllers[i].plant_held(tau)
        sw.step()
        ob = w.obstacles.at_tick(sw.k)
        lowest = min(lowest, min(float(distance_terms(w.q[i], w.dq[i], *ob, geom)[0].min()) for i in range(len(w.q))))
    return lowest


@pytest.mark.slow
@pytest.mark.parametrize("fixed", [True, False], ids=["brake-with-barrier-rows", "control-session-11"])
def test_with_most_commands_late_followers_stay_out_of_ob1(fixed: bool, monkeypatch) -> None:  # noqa: ANN001
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=110.0))
    if not fixed:
        for mod in (barriers, obcbf_fast):
            monkeypatch.setattr(mod, "ecbf_switch_rate", lambda a1, a0: math.inf)
    lowest = late_command_run(sc, 0.7, fixed)
    if fixed:
        assert lowest > 0.0  # 0.101 on this host (130 s; 0.098 and 0.103 with 30 % and 90 % late)
    else:
        assert lowest < -0.1  # -1.18 on this host
