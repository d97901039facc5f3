"""Run a whole scenario in one process: the reference for every other transport.

Each tick k (t = k dt):

1. every follower publishes (q, dq, v_hat) with seq k, every leader (q, dq);
2. netem schedules each message on each out-link (due tick >= k + 1);
3. every follower takes the messages due by k and computes its torque;
4. :class:`world.tick.TickCore` measures and records the tick, and the world
   integrates the true plants over [t, t + dt] with torques held.

The Zenoh transport runs the same four phases across processes, with the same
cores (the same tick core in the world process), so with the lockstep clock it
gives the same digest and the same ``timeseries.npz``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from agent.law.make import make_controller
from agent.setup import follower_specs
from agent.spec import NeighborState, ObstacleState
from netem.link import Impairments, Inbox
from netem.schedule import due_tick
from netem.topology import build_links, class_schedules
from runtime.metrics import digest_of
from wire.derived import n_ticks
from wire.scenario import Scenario
from world.core import World
from world.tick import RECORD_EVERY, TickCore

__all__ = ["Swarm", "RunResult", "run_inproc"]


@dataclass
class RunResult:
    summary: dict
    series: dict[str, np.ndarray] = field(default_factory=dict)


class Swarm:
    """The whole swarm advanced tick by tick in one process."""

    def __init__(
        self,
        sc: Scenario,
        record_every: int = RECORD_EVERY,
        imp: Impairments | None = None,
        on_frame: Callable[[dict], None] | None = None,
    ) -> None:
        self.sc = sc
        self.dt = sc.run.control_period_s
        self.world = World(sc)
        self.controllers = [make_controller(spec) for spec in follower_specs(sc)]
        self.ids = sc.follower_ids
        self.leader_ids = sc.leader_ids
        self.links = build_links(sc, imp)
        self.schedules = class_schedules(self.links)
        self.inboxes: dict[int, Inbox[NeighborState]] = {fid: Inbox() for fid in self.ids}
        self.core = TickCore(sc, record_every, on_frame, self.schedules)
        self.names = self.core.names
        self.metrics = self.core.metrics
        self.k = 0

    def step(self) -> None:
        k, dt, w = self.k, self.dt, self.world
        t = k * dt
        lp, lv, _ = w.leaders.at_tick(k)
        op, ov, oa = w.obstacles.at_tick(k)
        obstacles = ObstacleState(op, ov, oa)
        # phase 1: one snapshot of the sent states; rows are views into private copies nobody mutates
        qs, dqs = w.q.copy(), w.dq.copy()
        msgs: dict[int, NeighborState] = {}
        for i, fid in enumerate(self.ids):
            pq, pdq, pv = self.controllers[i].published_state(qs[i], dqs[i])
            msgs[fid] = NeighborState(fid, k, pq.copy(), pdq.copy(), pv.copy())
        for j, lid in enumerate(self.leader_ids):
            msgs[lid] = NeighborState(lid, k, lp[j], lv[j], lv[j])
        # phase 2: without impairments every link of a class delivers at the same tick
        class_delay = {ci: sched(t) for ci, sched in self.schedules.items()}
        class_due = {ci: due_tick(k, delay, dt) for ci, delay in class_delay.items()}
        for ci, link in self.links:
            if link.imp.any:
                for due in link.due_ticks(k, class_delay[ci]):
                    self.inboxes[link.dst].push(due, msgs[link.src])
            else:
                self.inboxes[link.dst].push(class_due[ci], msgs[link.src])
        # phase 3: every controller's step (timed here: the pure step has no clock)
        taus = np.zeros_like(w.q)
        s_all = np.zeros((len(self.ids), len(self.names)))
        modes = []
        for i, fid in enumerate(self.ids):
            t0 = time.perf_counter_ns()
            out = self.controllers[i].step(k, w.q[i], w.dq[i], self.inboxes[fid].pop_due(k), obstacles)
            self.core.timing(time.perf_counter_ns() - t0, out.qp_ns, out.stale)
            taus[i] = out.tau
            s_all[i] = out.s
            modes.append(out.mode)
        # phase 4
        theta_hat = np.array([c.theta_hat for c in self.controllers])
        self.core.close(k, w.q, w.dq, lp, op, s_all, modes, taus, theta_hat)
        w.advance(taus)
        self.core.substeps(w.substep_t, w.substep_s)
        self.k += 1

    def digest(self) -> str:
        return digest_of(self.world.q, self.world.dq, *[c.state_vector() for c in self.controllers])

    def series(self) -> dict[str, np.ndarray]:
        return self.core.series()


def run_inproc(
    sc: Scenario,
    progress: Callable[[int, int], None] | None = None,
    record_every: int = RECORD_EVERY,
    imp: Impairments | None = None,
    on_frame: Callable[[dict], None] | None = None,
) -> RunResult:
    """Run ``sc`` for its whole duration; ``progress(k, n)`` is called now and then.

    ``on_frame(frame)`` receives every recorded tick (the keys of :data:`world.tick.KEYS`,
    one tick's values each) -- the hook for live viewers.
    """
    swarm = Swarm(sc, record_every=record_every, imp=imp, on_frame=on_frame)
    n = n_ticks(sc)
    t0 = time.perf_counter()
    for k in range(n):
        swarm.step()
        if progress is not None and (k % 200 == 0 or k == n - 1):
            progress(k + 1, n)
    wall = time.perf_counter() - t0
    summary = swarm.metrics.summary()
    summary.update({"wall_s": wall, "steps": n, "digest": swarm.digest(), "transport": "inproc",
                    "filter": sc.safety.filter, "barrier": sc.safety.barrier, "seed": sc.run.seed,
                    "duration_s": n * sc.run.control_period_s, "barriers": swarm.names,
                    "plant_faults": swarm.world.fault_summary(swarm.ids)})
    return RunResult(summary, swarm.series())
