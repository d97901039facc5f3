"""Run a whole scenario in one process: the reference for every other transport.

Each tick k (t = k dt):

1. every follower publishes (q, dq, v_hat) with seq k, every leader (q, dq);
2. netem schedules each message on each out-link (due tick >= k + 1);
3. every follower takes the messages due by k and computes its torque;
4. the world integrates the true plants over [t, t + dt] with torques held.

The Zenoh transport runs the same four phases across processes, with the same
cores, so with the lockstep clock it gives the same digest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from agent.controller import FollowerController, NeighborState, ObstacleState
from agent.graph import build_graph
from agent.setup import follower_specs
from netem.link import Impairments, Inbox, Link
from netem.schedule import DelaySchedule, due_tick
from wire.expr import Expr
from wire.scenario import Scenario
from world.core import World

from .metrics import Metrics, digest_of

__all__ = ["Swarm", "RunResult", "run_inproc", "barrier_names", "build_links"]


def barrier_names(sc: Scenario) -> list[str]:
    names = [ob.name or f"ob{ob.id}" for ob in sc.obstacle]
    names += [c.name or f"c{i + 1}" for i, c in enumerate(sc.constraint)]
    return names


def build_links(sc: Scenario, imp: Impairments | None = None) -> list[tuple[int, Link]]:
    """(class index, link) for every edge of the scenario."""
    out = []
    for ci, dc in enumerate(sc.delay_class):
        sched = DelaySchedule(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.seed, ci)
        for src, dst in dc.edges:
            out.append((ci, Link(src, dst, sched, sc.run.control_period_s, imp or Impairments(), sc.run.seed)))
    return out


@dataclass
class RunResult:
    summary: dict
    series: dict[str, np.ndarray] = field(default_factory=dict)


class Swarm:
    """The whole swarm advanced tick by tick in one process."""

    def __init__(
        self,
        sc: Scenario,
        record_every: int = 10,
        imp: Impairments | None = None,
        on_frame: Callable[[dict], None] | None = None,
    ) -> None:
        self.sc = sc
        self.dt = sc.run.control_period_s
        self.world = World(sc)
        self.graph = build_graph(sc)
        self.W = self.graph.containment_matrix()
        self.controllers = [FollowerController(spec) for spec in follower_specs(sc)]
        self.ids = sc.follower_ids
        self.index = {fid: i for i, fid in enumerate(self.ids)}
        self.leader_ids = sc.leader_ids
        self.links = build_links(sc, imp)
        self.schedules = {ci: link.schedule for ci, link in self.links}
        self.inboxes: dict[int, Inbox[NeighborState]] = {fid: Inbox() for fid in self.ids}
        self.names = barrier_names(sc)
        self.metrics = Metrics(list(self.ids), self.names, self.dt)
        self.record_every = record_every
        self.rec: dict[str, list] = {k: [] for k in ("t", "q", "dq", "target", "leaders", "obstacles", "s", "err", "tau", "mode", "theta_hat", "delay", "fallback")}
        self.on_frame = on_frame
        self.k = 0
        self.delays_seen: list[tuple[int, float]] = []

    def step(self) -> None:
        k, dt, w = self.k, self.dt, self.world
        t = k * dt
        lp, lv, _ = w.leaders.at_tick(k)
        op, ov, oa = w.obstacles.at_tick(k)
        obstacles = ObstacleState(op, ov, oa)
        # one snapshot of the sent states; rows are views into private copies nobody mutates
        qs, dqs = w.q.copy(), w.dq.copy()
        msgs: dict[int, NeighborState] = {}
        for i, fid in enumerate(self.ids):
            msgs[fid] = NeighborState(fid, k, qs[i], dqs[i], self.controllers[i].v_hat.copy())
        for j, lid in enumerate(self.leader_ids):
            msgs[lid] = NeighborState(lid, k, lp[j], lv[j], lv[j])
        class_delay = {ci: sched(t) for ci, sched in self.schedules.items()}
        # without impairments every link of a class delivers at the same tick
        class_due = {ci: due_tick(k, delay, dt) for ci, delay in class_delay.items()}
        for ci, link in self.links:
            if link.imp.any:
                for due in link.due_ticks(k, class_delay[ci]):
                    self.inboxes[link.dst].push(due, msgs[link.src])
            else:
                self.inboxes[link.dst].push(class_due[ci], msgs[link.src])
        taus = np.zeros_like(w.q)
        s_all = np.zeros((len(self.ids), len(self.names)))
        modes = []
        for i, fid in enumerate(self.ids):
            out = self.controllers[i].step(k, w.q[i], w.dq[i], self.inboxes[fid].pop_due(k), obstacles)
            taus[i] = out.tau
            s_all[i] = out.s
            modes.append(out.mode)
            self.metrics.step_ns.append(out.step_ns)
            if out.qp_ns:
                self.metrics.qp_ns.append(out.qp_ns)
            self.metrics.stale += out.stale
        target = self.W @ lp
        err = np.linalg.norm(w.q - target, axis=1)
        self.metrics.observe(t, s_all, err, modes, taus)
        if k % self.record_every == 0:
            r = self.rec
            r["t"].append(t)
            r["q"].append(w.q.copy())
            r["dq"].append(w.dq.copy())
            r["target"].append(target)
            r["leaders"].append(lp.copy())
            r["obstacles"].append(op.copy())
            r["s"].append(s_all)
            r["err"].append(err)
            r["tau"].append(taus.copy())
            r["mode"].append([m in ("qp", "slack", "brake") for m in modes])
            r["fallback"].append([m == "brake" for m in modes])
            r["theta_hat"].append(np.array([c.theta_hat for c in self.controllers]))
            r["delay"].append([class_delay[ci] for ci in sorted(class_delay)])
            if self.on_frame is not None:
                self.on_frame({key: val[-1] for key, val in r.items()})
        w.advance(taus)
        self.k += 1

    def digest(self) -> str:
        return digest_of(self.world.q, self.world.dq, *[c.state_vector() for c in self.controllers])

    def series(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.rec.items()}


def run_inproc(
    sc: Scenario,
    progress: Callable[[int, int], None] | None = None,
    record_every: int = 10,
    imp: Impairments | None = None,
    on_frame: Callable[[dict], None] | None = None,
) -> RunResult:
    """Run ``sc`` for its whole duration; ``progress(k, n)`` is called now and then.

    ``on_frame(frame)`` receives every recorded tick (the keys of :meth:`Swarm.series`,
    one tick's values each) -- the hook for live viewers.
    """
    swarm = Swarm(sc, record_every=record_every, imp=imp, on_frame=on_frame)
    n = int(round(sc.run.duration_s / sc.run.control_period_s))
    t0 = time.perf_counter()
    for k in range(n):
        swarm.step()
        if progress is not None and (k % 200 == 0 or k == n - 1):
            progress(k + 1, n)
    wall = time.perf_counter() - t0
    summary = swarm.metrics.summary()
    summary.update({"wall_s": wall, "steps": n, "digest": swarm.digest(), "transport": "inproc",
                    "filter": sc.safety.filter, "barrier": sc.safety.barrier, "seed": sc.run.seed,
                    "duration_s": n * sc.run.control_period_s, "barriers": swarm.names})
    return RunResult(summary, swarm.series())
