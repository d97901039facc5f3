"""Observability sinks of a run: the Rerun live view and the MCAP recording.

:func:`open_sink` is the single entry point used by ``corral run`` (in-process
transport) and by the world node of the Zenoh transport: it returns an object
with ``frame(dict)`` and ``close()`` that writes ``DIR/run.rrd`` (and streams to
a viewer) and ``DIR/recording.mcap``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Protocol

from wire.scenario import Scenario

from .process_sink import ProcessSink
from .rerun_sink import APPLICATION_ID, TIMELINE, RerunSink, make_blueprint, recording_id_for

__all__ = ["open_sink", "FrameSink", "CompositeSink", "ProcessSink", "RerunSink", "recording_id_for", "make_blueprint",
           "APPLICATION_ID", "TIMELINE"]

log = logging.getLogger("corral.viz")

#: environment override of the shared recording id (the launcher can export it to every process)


class FrameSink(Protocol):
    """Anything that accepts the recorded frames of a run."""

    def frame(self, frame: dict) -> None: ...

    def close(self) -> None: ...


class CompositeSink:
    """Fan a frame out to several sinks; one failing sink never stops the others or the run.

    Parameters
    ----------
    sinks : list
        Objects with ``frame(dict)`` and ``close()``.
    out_dir : Path or None
        When given, :meth:`close` writes ``out_dir / "observability.json"`` with the sink counters.
    """

    def __init__(self, sinks: list[Any], out_dir: Path | None = None) -> None:
        self.sinks = list(sinks)
        self.out_dir = out_dir
        self.errors = 0

    def frame(self, frame: dict) -> None:
        for s in self.sinks:
            try:
                s.frame(frame)
            except Exception:
                self.errors += 1
                if self.errors <= 3:
                    log.exception("sink %s failed on a frame", type(s).__name__)

    def close(self) -> None:
        for s in self.sinks:
            try:
                s.close()
            except Exception:
                log.exception("closing sink %s failed", type(s).__name__)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "observability.json").write_text(json.dumps(self.stats(), indent=2, sort_keys=True))

    def stats(self) -> dict:
        """Counters of every sink (frames, drops, messages written)."""
        out: dict[str, Any] = {"sink_errors": self.errors}
        for s in self.sinks:
            if isinstance(s, RerunSink):
                out["rerun"] = {"path": str(s.path), "recording_id": s.recording_id, "frames_in": s.frames_in,
                                "frames_logged": s.frames_logged, "dropped": s.dropped}
            elif hasattr(s, "recorder"):
                out["mcap"] = {"path": str(s.recorder.path), **s.recorder.stats.as_dict()}
        return out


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
    sinks: list[Any] = []
    if rerun:
        try:
            sinks.append(RerunSink(sc, out_dir, viewer, url, recording_id=rid, threaded=threaded))
        except ImportError as exc:
            log.warning("rerun-sdk unavailable (%s): no run.rrd", exc)
    if mcap:
        from corral.record.frames import McapFrameSink

        sinks.append(McapFrameSink(sc, out_dir, rid))
    return CompositeSink(sinks, out_dir)
