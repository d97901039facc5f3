"""The recorded frames of a run, kept in memory or spooled to disk in chunks.

A frame is one recorded tick: one value per key of ``world.tick.KEYS`` (arrays and
lists of a fixed shape per key).  Kept as Python lists of small arrays, a 50 Hz soak's
frames grow the world's memory by tens of MB an hour, and ``corral soak``'s
``rss_bounded`` invariant breaks; the world therefore spools them: every
``chunk`` frames each key's values are stacked into one array and appended, as raw
bytes of a fixed dtype and shape, to ``DIR/<key>.bin``.  Memory is then one chunk,
whatever the run's length; :meth:`FrameSpool.arrays` reads the files back once, at the
end, for ``timeseries.npz``.  The bytes are those of ``np.asarray`` of the same
values, so the arrays equal the in-memory ones bit for bit (tested).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

__all__ = ["FrameSpool", "CHUNK_FRAMES"]

#: frames held in memory before a chunk goes to disk (~0.5 MB for a 10-follower frame)
CHUNK_FRAMES = 256


class FrameSpool:
    """Frames with fixed per-key shapes, in memory (``path=None``) or spooled to ``path``.

    Parameters
    ----------
    keys : sequence of str
        The keys of every frame, in order.
    path : Path, optional
        A directory of its own (created; emptied first); None keeps everything in memory.
    chunk : int
        Frames per chunk written to disk.
    """

    def __init__(self, keys: list[str], path: Path | None = None, chunk: int = CHUNK_FRAMES) -> None:
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.keys = list(keys)
        self.path = path
        self.chunk = chunk
        self._mem: dict[str, list] = {key: [] for key in self.keys}
        self._layout: dict[str, tuple[str, tuple[int, ...]]] = {}  # key -> (dtype, per-frame shape) on disk
        self._on_disk = 0
        if path is not None:
            if path.exists():
                shutil.rmtree(path)
            path.mkdir(parents=True)

    def __len__(self) -> int:
        return self._on_disk + len(self._mem[self.keys[0]]) if self.keys else 0

    def append(self, frame: dict) -> None:
        """One frame (a value per key); nothing is kept by reference."""
        for key in self.keys:
            self._mem[key].append(frame[key])
        if self.path is not None and len(self._mem[self.keys[0]]) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        """Write the frames in memory to disk (no-op in memory mode)."""
        if self.path is None or not self._mem[self.keys[0]]:
            return
        n = len(self._mem[self.keys[0]])
        for key in self.keys:
            block = np.asarray(self._mem[key])
            dtype, shape = block.dtype.str, tuple(block.shape[1:])
            known = self._layout.setdefault(key, (dtype, shape))
            if known != (dtype, shape):  # a frame's shape never changes within a run
                raise ValueError(f"frame key {key!r}: {dtype}{shape} after {known[0]}{known[1]}")
            with open(self.path / f"{key}.bin", "ab") as fh:
                fh.write(np.ascontiguousarray(block).tobytes())
            self._mem[key] = []
        self._on_disk += n
        (self.path / "layout.json").write_text(json.dumps({"frames": self._on_disk, "keys": {
            k: [d, list(s)] for k, (d, s) in self._layout.items()}}))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every frame so far, one array per key (empty dict before the first frame)."""
        if not len(self):
            return {}
        out = {}
        for key in self.keys:
            parts = []
            if self._on_disk:
                dtype, shape = self._layout[key]
                parts.append(np.fromfile(self.path / f"{key}.bin", dtype=np.dtype(dtype)).reshape(-1, *shape))
            if self._mem[key]:
                parts.append(np.asarray(self._mem[key]))
            out[key] = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return out

    def remove(self) -> None:
        """Delete the spool directory (after the arrays have been saved elsewhere)."""
        if self.path is not None and self.path.exists():
            shutil.rmtree(self.path)
