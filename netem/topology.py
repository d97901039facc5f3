"""The scenario's network: one :class:`~netem.link.Link` per edge, each with its class's schedule.

Every transport builds its links here, so every process of a run holds the same
schedules and the same seeded impairment streams.
"""

from __future__ import annotations

from wire.expr import Expr
from wire.scenario import Scenario

from .link import Impairments, Link
from .schedule import DelaySchedule

__all__ = ["build_links", "class_schedules"]


def build_links(sc: Scenario, imp: Impairments | None = None) -> list[tuple[int, Link]]:
    """(delay-class index, link) for every edge of the scenario, in file order."""
    out = []
    for ci, dc in enumerate(sc.delay_class):
        sched = DelaySchedule(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.seed, ci)
        for src, dst in dc.edges:
            out.append((ci, Link(src, dst, sched, sc.run.control_period_s, imp or Impairments(), sc.run.seed)))
    return out


def class_schedules(links: list[tuple[int, Link]]) -> dict[int, DelaySchedule]:
    """Delay-class index -> its schedule T_a(t) (the links of one class share it)."""
    return {ci: link.schedule for ci, link in links}
