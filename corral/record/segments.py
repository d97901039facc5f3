"""Recording segments and an emulated full disk (``corral soak``'s ``disk_full`` and ``recorder_kill``).

A recorder that is restarted (after a crash) or that lost its file to a full disk goes on
in a new *segment* rather than overwriting or appending to a torn file:
``recording.mcap``, then ``recording.<segment>.mcap`` for a restarted recorder and
``recording[.<segment>].r<n>.mcap`` after the n-th full disk.  Readers take every
segment in order (:func:`segments`), each readable to its last complete chunk
(:func:`corral.record.recover.read_mcap`).

The full disk is emulated rather than made: a size-capped directory needs root (a tmpfs
or loop mount), which neither CI nor this project's tests have.  :class:`CappedFile`
refuses writes with ``ENOSPC`` from the moment it is told the disk is full (the
recorder's SIGUSR1) -- what the recorder then does is exactly what it does on a real
full disk, since the error comes through the same ``write`` call.  SIGUSR2 says the
space is back: the recorder starts the next segment.
"""

from __future__ import annotations

import errno
import json
import re
import time
from pathlib import Path
from typing import IO

__all__ = ["CappedFile", "note_event", "segment_path", "segments"]


class CappedFile:
    """A binary file whose writes fail with ENOSPC once :attr:`full` is set (an emulated full disk)."""

    def __init__(self, path: Path) -> None:
        self._f: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed by close()
        self.full = False

    def write(self, data: bytes | bytearray | memoryview) -> int:
        if self.full:
            raise OSError(errno.ENOSPC, "No space left on device (emulated, corral soak disk_full)")
        return self._f.write(data)

    def flush(self) -> None:
        if not self.full:
            self._f.flush()

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass


def segment_path(out: Path, segment: int = 0, rotation: int = 0) -> Path:
    """``out/recording.mcap``, ``out/recording.<segment>.mcap``, ``out/recording[.<segment>].r<rotation>.mcap``."""
    name = "recording" + (f".{segment}" if segment else "") + (f".r{rotation}" if rotation else "")
    return Path(out) / f"{name}.mcap"


def segments(out: Path) -> list[Path]:
    """Every recording segment in ``out``, in the order they were written."""
    pat = re.compile(r"^recording(?:\.(\d+))?(?:\.r(\d+))?\.mcap$")
    found = []
    for p in Path(out).glob("recording*.mcap"):
        m = pat.match(p.name)
        if m:
            found.append((int(m.group(1) or 0), int(m.group(2) or 0), p))
    return [p for *_, p in sorted(found)]


def note_event(out: Path, event: str, **info: object) -> None:
    """Append ``{t_wall, event, ...}`` to ``out/logs/recorder-events.jsonl`` (what a supervisor reads)."""
    path = Path(out) / "logs" / "recorder-events.jsonl"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps({"t_wall": time.time(), "event": event, **info}) + "\n")
    except OSError:
        pass
