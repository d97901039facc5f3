"""Observability sinks of a run: the Rerun live view and the MCAP recording.

:func:`open_sink` is the single entry point used by ``corral run`` (in-process
transport) and by the world node of the Zenoh transport: it returns an object
with ``frame(dict)`` and ``close()`` that writes ``DIR/run.rrd`` (and streams to
a viewer) and ``DIR/recording.mcap``.
"""

from __future__ import annotations

import logging
from pathlib import Path

from wire.scenario import Scenario

from .composite import CompositeSink, FrameSink, local_sinks
from .process_sink import ProcessSink
from .rerun_sink import APPLICATION_ID, TIMELINE, RerunSink, make_blueprint, recording_id_for

__all__ = ["open_sink", "FrameSink", "CompositeSink", "ProcessSink", "RerunSink", "recording_id_for", "make_blueprint",
           "APPLICATION_ID", "TIMELINE"]

log = logging.getLogger("corral.viz")

def open_sink(
    sc: Scenario,
    out_dir: Path,
    viewer: str = "none",
    url: str | None = None,
    *,
    recording_id: str | None = None,
    rerun: bool = True,
    mcap: bool = True,
    threaded: bool = True,
    child_process: bool = False,
) -> CompositeSink | ProcessSink:
    """The observability sink of one run.

    Parameters
    ----------
    sc : Scenario
    out_dir : Path
        Run directory: ``run.rrd``, ``recording.mcap`` and ``observability.json`` go there.
    viewer : {"none", "spawn", "connect"}
    url : str or None
        Viewer gRPC URL for ``connect``.
    recording_id : str or None
        Shared Rerun recording id (the caller passes ``CORRAL_RECORDING_ID``); default :func:`recording_id_for`.
    rerun, mcap : bool
        Which sinks to open.
    threaded : bool
        Log from background threads (default).
    child_process : bool
        Run the sinks in a child process (:class:`~corral.viz.process_sink.ProcessSink`): what the
        command lines use, so that the control loop's process pays a pickle per frame and no GIL
        hand-offs to logging threads.

    Returns
    -------
    CompositeSink or ProcessSink
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rid = recording_id or recording_id_for(out_dir)
    if child_process:
        return ProcessSink(sc, out_dir, viewer, url, recording_id=rid, rerun=rerun, mcap=mcap)
    return local_sinks(sc, out_dir, viewer, url, rid, rerun=rerun, mcap=mcap, threaded=threaded)
