"""The follower's inbox: bus state messages -> netem delay line -> controller messages.

:class:`NeighbourInbox` checks that a state message comes from an in-neighbour
and has the right dimensions, turns it into the controller's
:class:`agent.law.controller.NeighborState` (float64 arrays built from the exact
floats on the wire) and pushes it through the receiver-side
:class:`netem.node.DelayLine`.  The controller only ever receives the list that
:meth:`NeighbourInbox.pop_due` returns, the same list the in-process runner's
inbox gives it.
"""

from __future__ import annotations

import logging

import numpy as np

from agent.spec import NeighborState
from netem.faults import FaultPlan
from netem.link import Link
from netem.node import DelayLine
from wire.codec import Codec
from wire.messages import StateMsg

__all__ = ["NeighbourInbox"]

log = logging.getLogger("agent.process.inbox")


class NeighbourInbox:
    """In-neighbour states of one follower, delayed per link.

    Parameters
    ----------
    links : list[Link]
        The scenario's links whose ``dst`` is this follower.
    dt : float
        Control period, simulated seconds.
    dof : int
        Length of q, dq and v.
    codec : Codec
        Rejections of wrong-sized messages are counted here (reason ``shape``).
    speed : float
        Realtime clock speed.
    wall_clock : bool
        Release by wall clock (realtime) instead of by due tick (lockstep).
    plan : FaultPlan, optional
        Scheduled network faults (``corral soak``).

    Incarnations: each sender's messages carry its process incarnation (its start time in ns,
    so a restarted process has a larger one).  The first message of a larger incarnation is a
    rejoin (the sender's numbering starts over: :meth:`netem.node.DelayLine.rejoin`); a message
    of a smaller one is a stale process's and is rejected (reason ``incarnation``).
    """

    def __init__(self, links: list[Link], dt: float, dof: int, codec: Codec, speed: float = 1.0,
                 wall_clock: bool = False, plan: FaultPlan | None = None) -> None:
        self.line: DelayLine[NeighborState] = DelayLine({ln.src: ln for ln in links}, dt, speed,
                                                        wall_clock=wall_clock, plan=plan)
        self.dof = dof
        self.codec = codec
        self.neighbours = frozenset(ln.src for ln in links)
        self.dead: set[int] = set()
        self.incarnation: dict[int, int] = {}
        self.rejoined = 0

    def take(self, msg: StateMsg, where: str = "", now_wall: float | None = None) -> bool:
        """Accept a state message from the bus (False if it is rejected); ``now_wall``: receipt time."""
        d = self.dof
        if msg.agent_id not in self.neighbours:
            self.codec.reject("kind", where)
            return False
        if len(msg.q) != d or len(msg.dq) != d or len(msg.v) != d or msg.hdr.seq < 0:
            self.codec.reject("shape", where)
            return False
        inc, known = msg.hdr.incarnation, self.incarnation.get(msg.agent_id)
        if known is not None and inc != known:
            if inc < known:  # a stale process (paused past its restart, or a replay): not the sender any more
                self.codec.reject("incarnation", where)
                return False
            log.info("in-neighbour %d rejoined (new incarnation) at seq %d", msg.agent_id, msg.hdr.seq)
            self.line.rejoin(msg.agent_id)
            self.rejoined += 1
        self.incarnation[msg.agent_id] = inc
        ns = NeighborState(msg.agent_id, msg.hdr.seq, np.array(msg.q, dtype=float), np.array(msg.dq, dtype=float),
                           np.array(msg.v, dtype=float))
        self.line.push(msg.agent_id, msg.hdr.seq, ns, msg.hdr.t_send, now_wall)
        return True

    def complete_through(self, tick: int) -> bool:
        """Every live in-neighbour's messages sent before ``tick`` have arrived."""
        return not self.line.missing(tick, self.dead)

    def missing(self, tick: int) -> list[int]:
        return self.line.missing(tick, self.dead)

    def pop_due(self, tick: int, now_wall: float) -> list[NeighborState]:
        """The neighbour messages the controller receives at ``tick``."""
        return self.line.pop_due(tick, now_wall)
