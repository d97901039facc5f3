"""``corral world``: the world node (:mod:`world.node`) with the application's Rerun/MCAP sink."""

from __future__ import annotations

import argparse
from pathlib import Path

from runtime.settings import Settings
from wire.scenario import Scenario
from world.node import Sink
from world.node import main as world_main

__all__ = ["main", "open_world_sink"]


def open_world_sink(sc: Scenario, out: Path, args: argparse.Namespace, env: Settings) -> Sink:
    """DIR/run.rrd (and DIR/recording.mcap unless ``--no-mcap``: a bus recorder writes it), logged by a child
    process (:class:`corral.viz.ProcessSink`): no logging thread shares the world's loop and its GIL."""
    from .viz import open_sink

    return open_sink(sc, out, args.viewer, args.viewer_url, recording_id=env.recording_id, mcap=not args.no_mcap,
                     child_process=True)


def main(argv: list[str] | None = None) -> int:
    return world_main(argv, sink_factory=open_world_sink)
