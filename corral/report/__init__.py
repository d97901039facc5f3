"""Paper-figure reports of run directories (``corral report``, ``corral compare``)."""

from __future__ import annotations

from .load import RunData, RunDirError, load_run

__all__ = ["RunData", "RunDirError", "load_run"]
