"""Typed messages of the corral bus: one tagged union, one header.

Every message is a frozen msgspec struct that forbids unknown fields and has a
``kind`` tag, so a payload decodes to exactly one type or is rejected by
:mod:`wire.codec`.  Vectors travel as lists of float64 (msgpack keeps every bit,
which the lockstep digest needs).  Times: ``t_send`` is the sender's wall clock
(``time.time()``, seconds), ``t_s`` simulated seconds; ticks are integers.

Kinds
-----
``state``   a follower's (q, dq, v_hat) or a leader's (q, dq, v = dq) at tick ``seq``.
``tick``    the world's measurement broadcast for tick ``seq``: every follower's
            measured (q, dq) and the obstacles' (p, v, a).
``cmd``     a follower's torque for tick ``seq`` with its filter mode, safety values
            and step timing (the world feeds the run metrics with them).
``ctl``     lifecycle: ping / ready / start / stop / abort / lost / progress / probe.
``report``  a process's end-of-run report to the launcher.
"""

from __future__ import annotations

from typing import Any, Literal, Union

import msgspec

__all__ = [
    "Header",
    "StateMsg",
    "TickMsg",
    "CmdMsg",
    "CtlMsg",
    "ReportMsg",
    "Message",
    "CtlKind",
    "MESSAGE_TYPES",
]


class Header(msgspec.Struct, frozen=True, forbid_unknown_fields=True, array_like=True):
    """Who sent it (process name), which run of that process, which tick, when (wall s)."""

    sender: str
    incarnation: int
    seq: int
    t_send: float


class _Msg(msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag_field="kind"):
    hdr: Header


class StateMsg(_Msg, tag="state"):
    """State of agent ``agent_id`` sent at tick ``hdr.seq``."""

    agent_id: int
    q: list[float]
    dq: list[float]
    v: list[float]


class TickMsg(_Msg, tag="tick", omit_defaults=True):
    """World measurement broadcast for tick ``hdr.seq`` (rows in scenario follower order).

    ``tau_held``: the torque each plant was driven by over the period that ended at this tick
    (the follower's command, an older one the world held, or the world's brake); empty at the
    first tick.  A follower that learns from the plant's response (set-membership) closes the
    period with this torque, not with the one it sent.  An empty ``tau_held`` is not encoded
    (``omit_defaults``): a tick of a recording made before the field re-encodes byte for byte.
    ``slip_s``: how far the world's realtime clock has slipped behind the run's start plus k
    periods (``TickClock.slip``); every other node moves its own deadlines by as much.  Zero
    (not encoded) in lockstep and in a realtime run whose world never missed a deadline.
    """

    t_s: float
    q: list[list[float]]
    dq: list[list[float]]
    ob_p: list[list[float]]
    ob_v: list[list[float]]
    ob_a: list[list[float]]
    tau_held: list[list[float]] = []
    slip_s: float = 0.0


class CmdMsg(_Msg, tag="cmd"):
    """Torque of follower ``agent_id`` for tick ``hdr.seq``, with what the run records of that step:
    the filter ``mode``, the controller's safety values ``s``, timings, stale inputs, and the
    parameter estimate ``theta_hat`` after the step (the world records it as the in-process run does)."""

    agent_id: int
    tau: list[float]
    mode: str
    s: list[float]
    step_ns: int
    qp_ns: int
    stale: int
    theta_hat: list[float] = []


CtlKind = Literal["ping", "ready", "start", "stop", "abort", "lost", "progress", "probe"]


class CtlMsg(_Msg, tag="ctl"):
    """Lifecycle message.

    ``start`` carries the realtime start time ``t0_wall`` (wall s) shared by every node;
    ``progress`` carries the world's tick in ``hdr.seq`` and the tick count in ``value``;
    ``abort`` and ``lost`` carry a one-line ``reason``.
    """

    what: CtlKind
    reason: str = ""
    t0_wall: float = 0.0
    value: int = 0


class ReportMsg(_Msg, tag="report"):
    """End-of-run report of one process.

    ``status`` is ``ok``, ``aborted`` or ``failed``; ``counters`` hold message counts
    (sent, delivered, dropped, rejected, duplicated, late, deadline_misses, stale, ...);
    ``stats`` hold timing figures in microseconds; ``state_vector`` is the follower's
    controller state for the digest; ``body`` carries the world's metrics summary.
    """

    proc: str
    role: str
    status: str
    reason: str = ""
    counters: dict[str, int] = {}
    stats: dict[str, float] = {}
    state_vector: list[float] = []
    final_q: list[list[float]] = []
    final_dq: list[list[float]] = []
    delays: list[list[float]] = []
    body: dict[str, Any] = {}


Message = Union[StateMsg, TickMsg, CmdMsg, CtlMsg, ReportMsg]
MESSAGE_TYPES: tuple[type, ...] = (StateMsg, TickMsg, CmdMsg, CtlMsg, ReportMsg)
