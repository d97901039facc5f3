"""Recording runs to MCAP: the non-blocking recorder, the in-process frame sink, recovery."""

from __future__ import annotations

from .mcap_recorder import McapRecorder, RecorderStats
from .recover import Recovered, read_mcap, repair

__all__ = ["McapRecorder", "RecorderStats", "Recovered", "read_mcap", "repair"]
