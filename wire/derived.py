"""Facts every layer derives the same way from a validated scenario.

Pure functions of :class:`~wire.scenario.Scenario`: the barrier names (the columns of
every ``s`` array), the number of ticks of a run, the in-neighbours of each follower.
"""

from __future__ import annotations

from .scenario import Scenario

__all__ = ["barrier_names", "n_ticks", "in_neighbours"]


def barrier_names(sc: Scenario) -> list[str]:
    """Obstacles first (``name`` or ``ob<id>``), then constraints (``name`` or ``c<i>``)."""
    names = [ob.name or f"ob{ob.id}" for ob in sc.obstacle]
    names += [c.name or f"c{i + 1}" for i, c in enumerate(sc.constraint)]
    return names


def n_ticks(sc: Scenario) -> int:
    """Control ticks of the whole run: ``round(duration_s / control_period_s)``."""
    return int(round(sc.run.duration_s / sc.run.control_period_s))


def in_neighbours(sc: Scenario) -> dict[int, list[int]]:
    """Follower id -> sorted ids of its in-neighbours (followers and leaders), over every delay class."""
    inn: dict[int, list[int]] = {f.id: [] for f in sc.follower}
    for dc in sc.delay_class:
        for src, dst in dc.edges:
            inn[dst].append(src)
    return {fid: sorted(v) for fid, v in inn.items()}
