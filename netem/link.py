"""Network emulation of one directed link and of a receiver's inbox.

Pure and seeded.  A message sent at tick s on link src -> dst is delivered at
the tick given by the link's delay class (:mod:`netem.schedule`), optionally
impaired by loss, duplication, reordering and jitter.  Every draw is a
counter-based hash of (seed, src, dst, seq, purpose), not a sequential RNG, so
the receiver can predict exactly which messages are due by a tick -- what the
lockstep clock needs to be deterministic -- and the outcome does not depend
on the order in which messages are pushed.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Generic, TypeVar

from .schedule import DelaySchedule, due_tick

__all__ = ["Impairments", "Link", "Inbox", "unit_hash"]

T = TypeVar("T")
_MASK = (1 << 64) - 1


def _splitmix(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def unit_hash(*keys: int) -> float:
    """Deterministic uniform number in [0, 1) from integer keys."""
    h = 0x1234ABCD
    for key in keys:
        h = _splitmix(h ^ (key & _MASK))
    return (h >> 11) * (1.0 / (1 << 53))


@dataclass(frozen=True)
class Impairments:
    """Extra impairments on top of the delay schedule (all off by default)."""

    loss: float = 0.0  # probability a message is dropped
    duplicate: float = 0.0  # probability a second copy is delivered later
    reorder: float = 0.0  # probability a message is held back (later ones overtake it)
    reorder_ticks: int = 5  # how long a held-back message waits, at most
    jitter_s: float = 0.0  # uniform extra delay in [0, jitter_s]

    @property
    def any(self) -> bool:
        return bool(self.loss or self.duplicate or self.reorder or self.jitter_s)


class Link:
    """Directed link src -> dst with a delay schedule and impairments."""

    def __init__(self, src: int, dst: int, schedule: DelaySchedule, dt: float, imp: Impairments, seed: int) -> None:
        self.src, self.dst = src, dst
        self.schedule = schedule
        self.dt = dt
        self.imp = imp
        self.seed = seed

    def due_ticks(self, seq: int, base_delay_s: float | None = None) -> list[int]:
        """Delivery ticks of the copies of message ``seq`` (empty if it is lost).

        ``base_delay_s`` lets a caller reuse T_a(s*dt) computed once for a class.
        """
        delay = self.schedule(seq * self.dt) if base_delay_s is None else base_delay_s
        imp = self.imp
        if not imp.any:
            return [due_tick(seq, delay, self.dt)]
        key = (self.seed, self.src, self.dst, seq)
        if imp.loss and unit_hash(*key, 1) < imp.loss:
            return []
        if imp.jitter_s:
            delay += imp.jitter_s * unit_hash(*key, 2)
        due = due_tick(seq, delay, self.dt)
        if imp.reorder and unit_hash(*key, 3) < imp.reorder:
            due += 1 + int(unit_hash(*key, 4) * imp.reorder_ticks)
        out = [due]
        if imp.duplicate and unit_hash(*key, 5) < imp.duplicate:
            out.append(due + 1 + int(unit_hash(*key, 6) * 3))
        return out

    def last_due_seq(self, tick: int, after_seq: int) -> int | None:
        """Largest seq in (after_seq, tick) whose first copy is due by ``tick``, if any."""
        best = None
        for seq in range(tick - 1, after_seq, -1):
            dues = self.due_ticks(seq)
            if dues and min(dues) <= tick:
                best = seq
                break
            if seq < tick - 1 - math.ceil(60.0 / self.dt):
                break
        return best


class Inbox(Generic[T]):
    """Messages waiting for their due tick (a receiver-side delay line)."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, T]] = []
        self._n = 0

    def push(self, due: int, item: T) -> None:
        heapq.heappush(self._heap, (due, self._n, item))
        self._n += 1

    def pop_due(self, tick: int) -> list[T]:
        out = []
        heap = self._heap
        while heap and heap[0][0] <= tick:
            out.append(heapq.heappop(heap)[2])
        return out

    def __len__(self) -> int:
        return len(self._heap)
