"""What a receiver can notice about its in-links by itself: gaps, copies, disorder, lateness, skew.

The soak's nemeses are injected by one piece of code and must be *detected* by another:
:class:`LinkDetector` sees only what a receiver sees (the seq and ``t_send`` of each message,
its own clock, the tick it releases a message at) and counts, per kind and per second of
simulated time, what does not look like a healthy link:

``gap``       a released seq more than one past the newest released one (messages lost);
``duplicate`` a seq released twice;
``reorder``   a seq older than the newest one released;
``late``      released more than ``late_slack_s`` after the delay its class promises;
``clock``     a ``t_send`` further than ``skew_s`` from the receiver's clock (on one host the
              clocks agree to well under a millisecond; the delay line then counts the delay
              from receipt, so a sender's clock cannot hold back or hurry its own messages).

Pure: time comes in as arguments.
"""

from __future__ import annotations

from collections import Counter, deque

__all__ = ["DETECT_KINDS", "LinkDetector"]

DETECT_KINDS = ("gap", "duplicate", "reorder", "late", "clock")


class LinkDetector:
    """Per-sender checks of released messages; counts per kind and per simulated second.

    Parameters
    ----------
    dt : float
        Control period, s.
    late_slack_s : float
        Lateness beyond the configured delay that counts as ``late``.
    skew_s : float
        Largest ``|t_send - now|`` (wall seconds, one host) that is not a clock skew.
    """

    def __init__(self, dt: float, late_slack_s: float = 0.3, skew_s: float = 0.25) -> None:
        self.dt = dt
        self.late_slack_s = late_slack_s
        self.skew_s = skew_s
        self.newest: dict[int, int] = {}
        self._recent: dict[int, deque[int]] = {}
        self.counts: Counter[str] = Counter()
        self.per_s: dict[str, Counter[int]] = {k: Counter() for k in DETECT_KINDS}

    def _count(self, kind: str, tick: int, n: int = 1) -> None:
        self.counts[kind] += n
        self.per_s[kind][int(tick * self.dt)] += n

    def sent_time(self, t_send: float, now_wall: float, tick: int) -> float:
        """The send time to count a delay from: ``t_send``, or ``now_wall`` when it is skewed."""
        if abs(t_send - now_wall) > self.skew_s:
            self._count("clock", tick)
            return now_wall
        return t_send

    def forget(self, src: int) -> None:
        """A new incarnation of ``src``: its seq numbering starts over from where it rejoined."""
        self.newest.pop(src, None)
        self._recent.pop(src, None)

    def released(self, src: int, seq: int, tick: int, tick_delay_s: float, configured_s: float) -> None:
        """Message ``seq`` of ``src`` released at ``tick`` after ``tick_delay_s`` (class delay ``configured_s``)."""
        recent = self._recent.get(src)
        if recent is None:
            recent = self._recent[src] = deque(maxlen=64)
        newest = self.newest.get(src)
        if seq in recent:
            self._count("duplicate", tick)
            return
        recent.append(seq)
        if newest is not None:
            if seq > newest + 1:
                self._count("gap", tick, seq - newest - 1)
            elif seq < newest:
                self._count("reorder", tick)
        if newest is None or seq > newest:
            self.newest[src] = seq
        if tick_delay_s - configured_s > self.late_slack_s:
            self._count("late", tick)

    def buckets(self) -> dict[str, list[list[int]]]:
        """``{kind: [[second, count], ...]}`` for the kinds seen (the agent's report)."""
        return {k: sorted([s, n] for s, n in c.items()) for k, c in self.per_s.items() if c}
