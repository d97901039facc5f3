"""Names and layout of the Rerun recording: ids, timeline, entity names, the default blueprint."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

from wire.scenario import Scenario

from .geometry import workspace_bounds

__all__ = ["APPLICATION_ID", "TIMELINE", "recording_id_for", "barrier_labels", "entity_name", "make_blueprint"]

APPLICATION_ID = "corral"
TIMELINE = "sim"


def recording_id_for(out_dir: Path | str) -> str:
    """The Rerun recording id shared by every process of the run writing into ``out_dir``.

    Parameters
    ----------
    out_dir : Path or str
        The run directory; its resolved absolute path names the run.

    Returns
    -------
    str
        A UUID (version 5) string, the same in every process that passes the same directory.
    """
    return str(uuid.uuid5(uuid.NAMESPACE_URL, "corral-run:" + str(Path(out_dir).resolve())))


def barrier_labels(sc: Scenario) -> list[str]:
    """Barrier names in the order of ``frame['s']`` columns (obstacles, then constraints)."""
    names = [ob.name or f"ob{ob.id}" for ob in sc.obstacle]
    names += [c.name or f"c{i + 1}" for i, c in enumerate(sc.constraint)]
    return names


def entity_name(name: str) -> str:
    """A path-safe entity part for a barrier name such as ``q1+q2<=184``."""
    safe = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name)
    return safe or "unnamed"


def make_blueprint(sc: Scenario) -> Any:
    """The default layout: the 2-D workspace left, time-series panels right.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    import rerun.blueprint as rrb

    xmin, ymin, xmax, ymax = workspace_bounds(sc)
    per_barrier = [
        rrb.TimeSeriesView(origin=f"/metrics/s/{entity_name(n)}", name=f"s {n}") for n in barrier_labels(sc)
    ]
    right = rrb.Vertical(
        rrb.TimeSeriesView(origin="/metrics/err", name="containment error |q_i - target_i|"),
        rrb.Tabs(
            rrb.TimeSeriesView(origin="/metrics/s_min", name="min_i s_k (all barriers)"),
            *per_barrier,
        ),
        rrb.Tabs(
            rrb.TimeSeriesView(origin="/metrics/qp", name="QP activity / fallbacks"),
            rrb.TimeSeriesView(origin="/metrics/delay", name="link delays (s)"),
            rrb.TimeSeriesView(origin="/metrics/tau_norm", name="|tau_i|"),
        ),
        rrb.TextLogView(origin="/events", name="events"),
        row_shares=[3, 3, 3, 2],
    )
    world = rrb.Spatial2DView(
        origin="/world",
        name="workspace",
        visual_bounds=rrb.VisualBounds2D(x_range=[xmin, xmax], y_range=[ymin, ymax]),
    )
    return rrb.Blueprint(rrb.Horizontal(world, right, column_shares=[3, 2]), collapse_panels=True)
