"""Scheduled network faults on top of a link's delays: a soak's netem nemeses, pure and seeded.

A :class:`FaultPlan` is a list of :class:`NetFault` windows ``[k0, k1)`` in ticks of the
*sent* message's sequence number.  Every receiver is started with the same plan (a JSON
file, ``--netem-faults``); its delay line asks the plan what happens to message ``seq`` on
link src -> dst (:meth:`FaultPlan.apply`), and a sender asks it for the offset of its own
``t_send`` (:meth:`FaultPlan.clock_offset_s`).  Why a plan given at start rather than a
control message at run time: the outcome is then a pure function of (plan, link, seq) like
the rest of netem, so a lockstep run under faults stays reproducible; and there is no
control key that a rogue participant could use to switch faults on (no ACL to write).

Kinds
-----
``loss``
    A Gilbert-Elliott burst: a two-state chain (good/bad) over the window's ticks, drawn
    from counter-based hashes of (seed, link, seq) -- so the state at seq is a pure function
    -- drops a message with ``loss_good`` or ``loss_bad``.
``delay_spike``
    Every copy is held ``value`` seconds longer (chosen beyond the scenario's bound phi).
``duplicate``, ``reorder``
    A second copy 1..3 ticks later, with probability 0.5; or a copy held back 1..10 ticks,
    with probability 0.3.
``partition``
    Messages between ``group`` and the other followers are dropped (leaders are in neither
    group: their links are untouched).
``clock_offset``
    Sender ``sender`` stamps ``t_send`` ``value`` seconds off (the receivers must notice).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import msgspec

from .link import unit_hash

__all__ = ["NET_KINDS", "FaultPlan", "NetFault", "load_plan"]

NetKind = Literal["loss", "delay_spike", "duplicate", "reorder", "partition", "clock_offset"]
NET_KINDS: tuple[str, ...] = ("loss", "delay_spike", "duplicate", "reorder", "partition", "clock_offset")

# Gilbert-Elliott parameters of a loss burst: P(good -> bad), P(bad -> good), loss in each state
GE_P_GB, GE_P_BG, GE_LOSS_GOOD, GE_LOSS_BAD = 0.15, 0.08, 0.05, 0.95
DUP_P, REORDER_P = 0.5, 0.3


class NetFault(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One fault window on the network, in ticks of the sent message's seq.

    Attributes
    ----------
    kind : str
        One of :data:`NET_KINDS`.
    k0, k1 : int
        The window ``[k0, k1)``.
    links : list of [src, dst]
        The links it acts on (empty: every link; ignored by ``partition`` and ``clock_offset``).
    group : list of int
        ``partition``: one side (the other followers are the other side).
    sender : int
        ``clock_offset``: whose ``t_send`` is off.
    value : float
        ``delay_spike``: extra delay, s; ``clock_offset``: the offset, s.
    seed : int
    """

    kind: NetKind
    k0: int
    k1: int
    links: list[list[int]] = []
    group: list[int] = []
    sender: int = -1
    value: float = 0.0
    seed: int = 0


class FaultPlan:
    """The windows of a soak's network faults; pure: answers depend only on (link, seq)."""

    def __init__(self, faults: list[NetFault] | tuple[NetFault, ...] = (), followers: frozenset[int] = frozenset()) -> None:
        self.faults = tuple(faults)
        self.followers = followers
        self._links = [frozenset((a, b) for a, b in f.links) for f in self.faults]
        self._ge: dict[tuple[int, int, int], list[bool]] = {}  # (fault, src, dst) -> bad state per tick

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _on(self, i: int, src: int, dst: int, seq: int) -> bool:
        f = self.faults[i]
        return f.k0 <= seq < f.k1 and (not self._links[i] or (src, dst) in self._links[i])

    def _bad(self, i: int, src: int, dst: int, seq: int) -> bool:
        """The Gilbert-Elliott state at ``seq`` (True: bad), the chain run from the window's start."""
        f = self.faults[i]
        chain = self._ge.get((i, src, dst))
        if chain is None:
            chain = self._ge[(i, src, dst)] = []
        bad = chain[-1] if chain else False
        while len(chain) <= seq - f.k0:
            u = unit_hash(f.seed, src, dst, f.k0 + len(chain), 21)
            bad = (u >= GE_P_BG) if bad else (u < GE_P_GB)
            chain.append(bad)
        return chain[seq - f.k0]

    def apply(self, src: int, dst: int, seq: int, dues: list[int], dt: float) -> list[int]:
        """The delivery ticks of message ``seq`` on src -> dst after the faults active at ``seq``."""
        for i, f in enumerate(self.faults):
            if not dues:
                break
            if f.kind == "partition":
                if f.k0 <= seq < f.k1 and src in self.followers and dst in self.followers \
                        and (src in f.group) != (dst in f.group):
                    return []
                continue
            if f.kind == "clock_offset" or not self._on(i, src, dst, seq):
                continue
            key = (f.seed, src, dst, seq)
            if f.kind == "loss":
                p = GE_LOSS_BAD if self._bad(i, src, dst, seq) else GE_LOSS_GOOD
                if unit_hash(*key, 22) < p:
                    return []
            elif f.kind == "delay_spike":
                extra = max(1, round(f.value / dt))
                dues = [d + extra for d in dues]
            elif f.kind == "duplicate":
                if unit_hash(*key, 23) < DUP_P:
                    dues = dues + [dues[0] + 1 + int(unit_hash(*key, 24) * 3)]
            elif f.kind == "reorder":
                if unit_hash(*key, 25) < REORDER_P:
                    dues = [d + 1 + int(unit_hash(*key, 26) * 10) for d in dues]
        return dues

    def clock_offset_s(self, sender: int, k: int) -> float:
        """How far off sender ``sender``'s clock is at tick ``k`` (0 outside every window)."""
        return sum(f.value for f in self.faults
                   if f.kind == "clock_offset" and f.sender == sender and f.k0 <= k < f.k1)


def load_plan(path: str | Path, followers: frozenset[int]) -> FaultPlan:
    """The plan in a JSON file (a list of :class:`NetFault`); raises ``ValueError`` naming the file."""
    try:
        faults = msgspec.json.decode(Path(path).read_bytes(), type=list[NetFault])
    except (OSError, msgspec.DecodeError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    return FaultPlan(faults, followers)


def dump_plan(faults: list[NetFault]) -> str:
    """The JSON of a plan (what :func:`load_plan` reads)."""
    return json.dumps([msgspec.to_builtins(f) for f in faults], indent=1)
