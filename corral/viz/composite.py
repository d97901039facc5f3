"""The in-process sinks of a run behind one ``frame`` / ``close``: :class:`CompositeSink`, :func:`local_sinks`."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Protocol

from wire.scenario import Scenario

from .rerun_sink import RerunSink

__all__ = ["FrameSink", "CompositeSink", "local_sinks"]

log = logging.getLogger("corral.viz")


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


def local_sinks(sc: Scenario, out_dir: Path, viewer: str, url: str | None, recording_id: str, *, rerun: bool,
                mcap: bool, threaded: bool) -> CompositeSink:
    """The Rerun and MCAP sinks of :func:`corral.viz.open_sink`, in this process."""
    sinks: list[Any] = []
    if rerun:
        try:
            sinks.append(RerunSink(sc, out_dir, viewer, url, recording_id=recording_id, threaded=threaded))
        except ImportError as exc:
            log.warning("rerun-sdk unavailable (%s): no run.rrd", exc)
    if mcap:
        from corral.record.frames import McapFrameSink

        sinks.append(McapFrameSink(sc, out_dir, recording_id))
    return CompositeSink(sinks, out_dir)
