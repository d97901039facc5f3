"""Overrides of a scenario's run and safety choices (the command line's ``--duration`` etc.).

One pure function, :func:`with_overrides`, so that the CLI, the launcher, the nodes,
the benchmarks and the tests change a scenario the same way, without building fake
``argparse.Namespace`` objects.  ``None`` means "keep the file's value".
"""

from __future__ import annotations


import msgspec

from .scenario import BARRIER_NAMES, FILTER_NAMES, Scenario, ScenarioError

__all__ = ["with_overrides"]

#: the filter and barrier names the controller knows (``corral run --filter/--barrier``)
FILTERS = FILTER_NAMES
BARRIERS = BARRIER_NAMES


def with_overrides(sc: Scenario, *, duration_s: float | None = None, seed: int | None = None,
                   control_period_s: float | None = None, filter: str | None = None,
                   barrier: str | None = None) -> Scenario:
    """``sc`` with the given run/safety fields replaced; raises :class:`ScenarioError` naming the key.

    Parameters
    ----------
    sc : Scenario
        A validated scenario.
    duration_s, seed, control_period_s : optional
        ``run.duration_s`` (> 0), ``run.seed``, ``run.control_period_s`` (in (0, duration]).
    filter, barrier : optional
        ``safety.filter`` (one of :data:`FILTERS`), ``safety.barrier`` (one of :data:`BARRIERS`).
    """
    run, safety = sc.run, sc.safety
    if duration_s is not None:
        if not duration_s > 0:
            raise ScenarioError(f"override run.duration_s: must be > 0, got {duration_s}")
        run = msgspec.structs.replace(run, duration_s=float(duration_s))
    if seed is not None:
        run = msgspec.structs.replace(run, seed=int(seed))
    if control_period_s is not None:
        if not control_period_s > 0 or control_period_s > run.duration_s:
            raise ScenarioError(f"override run.control_period_s: must be in (0, duration], got {control_period_s}")
        run = msgspec.structs.replace(run, control_period_s=float(control_period_s))
    if filter is not None:
        if filter not in FILTERS:
            raise ScenarioError(f"override safety.filter: must be one of {', '.join(FILTERS)}, got {filter!r}")
        safety = msgspec.structs.replace(safety, filter=filter)
    if barrier is not None:
        if barrier not in BARRIERS:
            raise ScenarioError(f"override safety.barrier: must be one of {', '.join(BARRIERS)}, got {barrier!r}")
        safety = msgspec.structs.replace(safety, barrier=barrier)
    if run is sc.run and safety is sc.safety:
        return sc
    return msgspec.structs.replace(sc, run=run, safety=safety)
