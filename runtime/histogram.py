"""Bounded-memory timing samples: exact while few, a log-bucket histogram once many.

A soak appends one timing sample per follower and tick (a step time, a jitter): kept
as a list that is 14 MB an hour per key at 50 Hz with ten followers, and with it the
``rss_bounded`` invariant of ``corral soak`` breaks.  :class:`TimingSamples` keeps the
first :data:`EXACT_MAX` samples exactly (every short run's percentiles are numpy's
own) and then folds them into fixed geometric buckets of relative width
:data:`BUCKET_RATIO` - 1, in the manner of HdrHistogram: constant memory, min and max
exact, a percentile within half a bucket (0.5 %) of the exact one.
"""

from __future__ import annotations

import math
from array import array

import numpy as np

__all__ = ["TimingSamples", "BUCKET_RATIO", "EXACT_MAX"]

#: samples kept exactly before the first fold (512 KB of int64)
EXACT_MAX = 65536
#: consecutive bucket edges differ by this factor: a bucket's midpoint is within 0.5 % of any value in it
BUCKET_RATIO = 1.01
_LOG_RATIO = math.log(BUCKET_RATIO)
#: bucket 0 holds values below 1 (e.g. 0 ns); buckets 1.. cover [r^(i-1), r^i) up to 2^63
_N_BUCKETS = int(math.ceil(63 * math.log(2) / _LOG_RATIO)) + 2


class TimingSamples:
    """Non-negative integer samples (nanoseconds) with an ``array``-like ``append`` and bounded memory.

    Examples
    --------
    >>> ts = TimingSamples()
    >>> for v in (100, 200, 300):
    ...     ts.append(v)
    >>> len(ts), float(ts.quantiles([0.5])[0])
    (3, 200.0)
    """

    def __init__(self, exact_max: int = EXACT_MAX) -> None:
        if exact_max < 1:
            raise ValueError(f"exact_max must be >= 1, got {exact_max}")
        self.exact_max = exact_max
        self._buf = array("q")
        self._counts: np.ndarray | None = None  # allocated at the first fold
        self._n_folded = 0
        self._min = math.inf
        self._max = -math.inf

    def append(self, value: int) -> None:
        self._buf.append(value)
        if len(self._buf) >= self.exact_max:
            self._fold()

    def extend(self, values) -> None:
        for v in values:
            self.append(int(v))

    def __len__(self) -> int:
        return self._n_folded + len(self._buf)

    @property
    def exact(self) -> bool:
        """Whether every sample is still held (quantiles are then numpy's exact ones)."""
        return self._counts is None

    def _fold(self) -> None:
        if not self._buf:
            return
        a = np.frombuffer(self._buf, dtype=np.int64).astype(float)
        self._min = min(self._min, float(a.min()))
        self._max = max(self._max, float(a.max()))
        idx = np.zeros(a.size, dtype=np.int64)
        pos = a >= 1.0
        idx[pos] = np.floor(np.log(a[pos]) / _LOG_RATIO).astype(np.int64) + 1
        if self._counts is None:
            self._counts = np.zeros(_N_BUCKETS, dtype=np.int64)
        self._counts += np.bincount(np.clip(idx, 0, _N_BUCKETS - 1), minlength=_N_BUCKETS)
        self._n_folded += a.size
        self._buf = array("q")

    def values(self) -> np.ndarray:
        """The exact samples (only while :attr:`exact`)."""
        if not self.exact:
            raise ValueError("the samples have been folded into a histogram")
        return np.frombuffer(self._buf, dtype=np.int64).astype(float) if self._buf else np.zeros(0)

    def quantiles(self, qs: list[float]) -> np.ndarray:
        """Quantiles (fractions in [0, 1]) of the samples; exact while few, else within 0.5 %."""
        if self.exact:
            v = self.values()
            return np.percentile(v, [100.0 * q for q in qs]) if v.size else np.zeros(len(qs))
        self._fold()
        assert self._counts is not None
        cum = np.cumsum(self._counts)
        n = int(cum[-1])
        out = []
        for q in qs:
            rank = min(max(int(math.ceil(q * n)), 1), n)  # the rank-th smallest sample's bucket
            i = int(np.searchsorted(cum, rank))
            mid = 0.0 if i == 0 else BUCKET_RATIO ** (i - 0.5)  # geometric midpoint of [r^(i-1), r^i)
            out.append(min(max(mid, self._min), self._max))
        return np.array(out)

    def min_max(self) -> tuple[float, float]:
        if self.exact:
            v = self.values()
            return (float(v.min()), float(v.max())) if v.size else (0.0, 0.0)
        self._fold()
        return self._min, self._max
