"""Receiver-side network emulation for one node: a delay line over its in-links.

The bus itself delivers every message as fast as it can; each receiving node
passes what it receives through a :class:`DelayLine` that holds a message sent
at tick s on link src -> dst until the tick ``Link.due_ticks(s)`` gives (the
scenario's delay class T_a(s dt), plus the optional seeded loss, duplication,
reordering and jitter of :class:`netem.link.Impairments`).  Because the due
ticks are a pure function of (seed, link, seq), the same messages are released
at the same ticks as in the in-process run, whatever the arrival order -- the
lockstep clock relies on it.  With the realtime clock the same line releases by
wall clock: at ``t_send + (due - s) dt / speed``, the same delay counted from the
moment the message was actually sent.

The controller never sees this module: the agent loop hands it the released
messages exactly as the in-process runner's :class:`netem.link.Inbox` does.

Every released message is recorded with the delay it experienced:
``(src, seq, configured_s, tick_delay_s, wall_delay_s)`` where ``configured_s`` is
T_a(s dt) of its class, ``tick_delay_s = (release tick - s) dt`` and
``wall_delay_s`` the measured wall time from send to release, times the clock
speed (simulated seconds; only meaningful with the realtime clock).
"""

from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass
from typing import Generic, TypeVar

from .detect import LinkDetector
from .faults import FaultPlan
from .link import Inbox, Link

__all__ = ["DelayLine", "DelayStats"]

log = logging.getLogger("netem.node")

T = TypeVar("T")


@dataclass
class DelayStats:
    """Running statistics of (experienced - configured) delay, simulated seconds."""

    n: int = 0
    tick_err_min_s: float = float("inf")
    tick_err_max_s: float = float("-inf")
    wall_err_min_s: float = float("inf")
    wall_err_max_s: float = float("-inf")
    wall_err_sum_s: float = 0.0

    def as_dict(self) -> dict[str, float]:
        if self.n == 0:
            return {"delay_n": 0.0}
        return {
            "delay_n": float(self.n),
            "delay_tick_err_min_s": self.tick_err_min_s,
            "delay_tick_err_max_s": self.tick_err_max_s,
            "delay_wall_err_min_s": self.wall_err_min_s,
            "delay_wall_err_max_s": self.wall_err_max_s,
            "delay_wall_err_mean_s": self.wall_err_sum_s / self.n,
        }


class DelayLine(Generic[T]):
    """The in-links of one receiver, each with its delay schedule and impairments.

    Parameters
    ----------
    links : dict[int, Link]
        In-link of each sender id (``link.dst`` is this receiver).
    dt : float
        Control period, simulated seconds.
    speed : float
        Clock speed (simulated seconds per wall second) for ``wall_delay_s``.
    record_max : int
        How many delay records to keep (the statistics cover every message).
    wall_clock : bool
        Release at the wall time ``t_send + (due - s) dt / speed`` (realtime clock: the
        delay counts from the actual send time) instead of at the due tick (lockstep).
    plan : FaultPlan, optional
        Scheduled network faults (a soak's nemeses) on top of the links' impairments.
    """

    def __init__(self, links: dict[int, Link], dt: float, speed: float = 1.0, record_max: int = 20000,
                 wall_clock: bool = False, plan: FaultPlan | None = None) -> None:
        self.links = links
        self.dt = dt
        self.speed = speed
        self.wall_clock = wall_clock
        self._wall: list[tuple[float, int, tuple[int, int, int, float, float, T]]] = []
        self._n = 0
        #: realtime: messages whose wall time came before their due tick, by due tick (_pop_wall)
        self._by_tick: list[tuple[int, int, tuple[int, int, int, float, float, T]]] = []
        self.inbox: Inbox[tuple[int, int, int, float, float, T]] = Inbox()
        self.watermark = {src: -1 for src in links}  # every seq <= watermark has arrived
        self._above: dict[int, set[int]] = {src: set() for src in links}
        self.received = 0
        self.delivered = 0
        self.dropped = 0
        self.duplicated = 0
        self.late = 0
        self.unknown = 0
        self.records: list[list[float]] = []
        self.record_max = record_max
        self.stats = DelayStats()
        self.plan = plan or FaultPlan()
        self.detect = LinkDetector(dt)

    def push(self, src: int, seq: int, item: T, t_send_wall: float, now_wall: float | None = None) -> bool:
        """Take a message from the bus; False if ``src`` is not an in-neighbour.

        ``now_wall`` (realtime): the receipt time; a ``t_send_wall`` further from it than the
        detector's skew bound is a skewed sender clock, and the delay counts from receipt.
        """
        link = self.links.get(src)
        if link is None:
            self.unknown += 1
            return False
        self.received += 1
        if now_wall is not None:  # a skewed sender clock is counted in both clocks; only realtime releases by it
            checked = self.detect.sent_time(t_send_wall, now_wall, seq)
            t_send_wall = checked if self.wall_clock else t_send_wall
        self._advance_watermark(src, seq)
        configured = link.schedule(seq * self.dt)  # T_a(s dt), evaluated once per message
        dues = link.due_ticks(seq, configured)
        if self.plan:
            dues = self.plan.apply(src, link.dst, seq, dues, self.dt)
        if not dues:
            self.dropped += 1
            return True
        if len(dues) > 1:
            self.duplicated += len(dues) - 1
        for due in dues:
            entry = (src, seq, due, configured, t_send_wall, item)
            if self.wall_clock:
                heapq.heappush(self._wall, (t_send_wall + (due - seq) * self.dt / self.speed, self._n, entry))
                self._n += 1
            else:
                self.inbox.push(due, entry)
        return True

    def _pop_wall(self, now_wall: float, tick: int) -> list[tuple[int, int, int, float, float, T]]:
        """Realtime: the messages whose wall-clock time has come *and* whose due tick ``tick`` has reached.

        The wall clock alone is not enough: a world that slipped (simulated time paused while it was
        late) or a receiver behind its schedule steps tick k after the wall time of later ticks, and
        the delay in simulated time -- Assumption 2's T(t) -- would shrink by that much (a 300 s
        realtime run on a loaded host: delivered up to 1.25 s before the delay stated).  A message
        whose wall time has come before its tick waits for that tick (``_by_tick``), not counted late.
        """
        out = []
        held = self._by_tick
        while held and held[0][0] <= tick:
            out.append(heapq.heappop(held)[2])
        heap, period = self._wall, self.dt / self.speed
        while heap and heap[0][0] <= now_wall:
            release, n, entry = heapq.heappop(heap)
            if entry[2] > tick:
                heapq.heappush(held, (entry[2], n, entry))
                continue
            if now_wall - release > period:  # released more than a period after its time
                self.late += 1
            out.append(entry)
        return out

    def rejoin(self, src: int) -> None:
        """``src`` came back as a new incarnation: its numbering restarts where it rejoined (the
        watermark of the lockstep clock and the detector's newest seq start over)."""
        self.watermark[src] = -1
        self._above[src] = set()
        self.detect.forget(src)

    def _advance_watermark(self, src: int, seq: int) -> None:
        wm = self.watermark[src]
        if self.wall_clock:  # realtime does not wait for gaps to fill: keep no set of seqs above one
            self.watermark[src] = max(wm, seq)
            return
        if seq == wm + 1:
            wm = seq
            above = self._above[src]
            while wm + 1 in above:
                above.discard(wm + 1)
                wm += 1
            self.watermark[src] = wm
        elif seq > wm + 1:
            self._above[src].add(seq)

    def complete_through(self, tick: int) -> bool:
        """True when every message any in-neighbour sent before ``tick`` has arrived.

        Messages sent at s are due at s + 1 or later, so this is exactly what is
        needed to release, at ``tick``, the same messages as the in-process run.
        """
        need = tick - 1
        return all(wm >= need for wm in self.watermark.values())

    def missing(self, tick: int, ignore: set[int] | frozenset[int] = frozenset()) -> list[int]:
        """In-neighbours whose messages up to ``tick - 1`` have not all arrived."""
        return [src for src, wm in self.watermark.items() if wm < tick - 1 and src not in ignore]

    def pop_due(self, tick: int, now_wall: float) -> list[T]:
        """Messages due by ``tick`` (in due order), recording the delay of each."""
        out: list[T] = []
        dt, speed, st = self.dt, self.speed, self.stats
        entries = self._pop_wall(now_wall, tick) if self.wall_clock else self.inbox.pop_due(tick)
        for src, seq, due, configured, t_send, item in entries:
            tick_delay = (tick - seq) * dt
            wall_delay = (now_wall - t_send) * speed
            te, we = tick_delay - configured, wall_delay - configured
            self.detect.released(src, seq, tick, wall_delay if self.wall_clock else tick_delay, configured)
            st.n += 1
            st.tick_err_min_s = min(st.tick_err_min_s, te)
            st.tick_err_max_s = max(st.tick_err_max_s, te)
            st.wall_err_min_s = min(st.wall_err_min_s, we)
            st.wall_err_max_s = max(st.wall_err_max_s, we)
            st.wall_err_sum_s += we
            if tick > due and not self.wall_clock:  # released after its due tick
                self.late += 1
            if len(self.records) < self.record_max:
                self.records.append([float(src), float(seq), configured, tick_delay, wall_delay])
            out.append(item)
        self.delivered += len(out)
        return out

    def counters(self) -> dict[str, int]:
        return {
            "received": self.received,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "duplicated": self.duplicated,
            "unknown_sender": self.unknown,
            "late": self.late,
            "pending": len(self.inbox) + len(self._wall) + len(self._by_tick),
            **{f"detect_{k}": v for k, v in self.detect.counts.items()},
        }
