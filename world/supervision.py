"""The world's supervision of the other processes: liveliness, readiness, safe behaviour.

The world is the only process that can keep a plant safe when its controller is
gone, so it is the one that watches the others.  :class:`Supervision` holds what it
knows about them and decides, per follower and tick, whether the follower's own
command may drive its plant or the brake must.

Readiness
---------
Before tick 0 every expected process (``--expect``) must have a liveliness token
and have answered ``ready`` (followers answer only once they have heard every
in-neighbour), and every ``--expect-alive`` process (the bus recorder) must have a
liveliness token; :meth:`Supervision.all_ready` says when.

Safe behaviour of a lost follower
---------------------------------
When a follower's liveliness token disappears (process killed or crashed) the
world drives its plant with the brake of :mod:`world.brake`, ``tau = -sigma K Mhat(q) dq``
scaled into ``+-tau_max`` (K and tau_max of the scenario's ``[control]``, ``Mhat`` the inertia of
the centre of the parameter box): the plant stops along its own velocity, without any
information from the lost controller.  With the realtime clock the
run goes on like that; with the lockstep clock the world applies the brake for
the tick it was waiting on, then aborts the run (exit status 3) with a message
naming the follower -- a lockstep run cannot be the in-process run any more and
must not hang.

Command watchdog (realtime): a follower's last command is held for at most
``CMD_TIMEOUT_TICKS`` ticks; after that (a starved or stuck controller) the world
applies the same brake until a fresh command arrives.  Counted as ``watchdog_ticks``.
Near a barrier a stale command is not held at all: :class:`world.hold.HoldGuard` brakes
from the first missed period when the held torque could reach the barrier within the
watchdog's bound (counted as ``hold_brakes``).

Rejoin (realtime): a lost follower whose controller comes back -- a restarted process
(a larger incarnation) or the same one whose token reappeared -- gets its plant back
with its first fresh command (:meth:`Supervision.on_rejoin`).  Every change (lost,
rejoined, watchdog on/off) goes into :attr:`Supervision.timeline` with its tick.
"""

from __future__ import annotations

import logging
from typing import Callable, Iterable, Literal

import numpy as np

from runtime.node import Node, Stop
from wire.keys import agent_proc
from wire.messages import CmdMsg
from wire.scenario import Scenario

from .brake import Brake

__all__ = ["Supervision", "ABORTED_LOST", "CMD_TIMEOUT_TICKS"]

# the world's logger: these lines belong to the world process's log, next to its tick loop
log = logging.getLogger("world.node")

ABORTED_LOST = 3  # exit status: lockstep run ended because a follower was lost
#: realtime command watchdog: a follower's last command is held at most this many ticks, then the brake
CMD_TIMEOUT_TICKS = 5
TIMELINE_MAX = 20000  # supervision changes kept for the report

#: why a follower's plant gets the brake instead of its command
Override = Literal["lost", "watchdog"]


class Supervision:
    """Liveliness and readiness of the run's processes, and the brake for lost or silent followers.

    Parameters
    ----------
    node : Node
        The world's bus node (for the ``lost`` notice to the launcher).
    sc : Scenario
        The run's scenario: follower ids, control period, ``K`` and ``tau_max`` of the brake.
    expect : iterable of str
        Processes that must be alive and ``ready`` before tick 0.
    expect_alive : iterable of str
        Processes that must only be alive before tick 0 (e.g. the bus recorder).
    """

    def __init__(self, node: Node, sc: Scenario, expect: Iterable[str], expect_alive: Iterable[str] = ()) -> None:
        self.node = node
        self.control = sc.control
        self.brake_law = Brake(sc)
        self.dt = sc.run.control_period_s
        self.followers = set(sc.follower_ids)
        self.expect = set(expect)
        self.expect_alive = set(expect_alive)  # only a liveliness token (no ``ready``): e.g. the bus recorder
        self.alive: set[str] = set()
        self.ready: set[str] = set()
        self.dead: dict[int, int] = {}  # follower id -> tick its token vanished
        self.braked: set[int] = set()
        self.finished = False  # set after stop: tokens vanishing then are processes leaving, not losses
        self.brake_ticks = 0
        self.watchdog_ticks = 0
        self.events: list[str] = []
        #: [tick, what, process, schedule tick] of every supervision change (bounded): lost, rejoined,
        #: watchdog_on, watchdog_off; the schedule tick is where the run's wall clock was (realtime; the
        #: world's own tick in lockstep): a world that fell behind notes a change at an earlier tick
        self.timeline: list[list] = []
        self.wall_tick: Callable[[], int] | None = None
        self.watchdogged: set[int] = set()
        self.returned: set[int] = set()  # lost followers whose token reappeared
        self.rejoins = 0

    def note(self, k: int, what: str, fid: int) -> None:
        if len(self.timeline) < TIMELINE_MAX:
            self.timeline.append([k, what, agent_proc(fid), k if self.wall_tick is None else self.wall_tick()])

    # -- what the bus says -------------------------------------------------------------
    def on_ready(self, sender: str) -> None:
        self.ready.add(sender)

    def on_liveliness(self, key: str, data: bytes, k: int) -> None:
        """A liveliness put (``b"+"``) or delete on ``key`` while the world is at tick ``k``."""
        proc = key.rsplit("/", 1)[-1]
        if data == b"+":
            self.alive.add(proc)
            if proc.startswith("agent-") and proc[6:].isdigit() and int(proc[6:]) in self.dead:
                self.returned.add(int(proc[6:]))
            return
        self.alive.discard(proc)
        if self.finished:  # leaving after stop is normal
            return
        if proc.startswith("agent-") and int(proc[6:]) in self.followers and int(proc[6:]) not in self.dead:
            fid = int(proc[6:])
            self.dead[fid] = k
            why = f"{proc} lost (liveliness token gone) at tick {k} (t = {k * self.dt:.2f} s); " \
                  f"braking its plant: {self.brake_law.law}"
            log.error("%s", why)
            self.events.append(why)
            self.note(k, "lost", fid)

    def on_rejoin(self, fid: int, k: int, new_incarnation: bool) -> bool:
        """A fresh command from follower ``fid`` at tick ``k``: a lost follower that came back (a new
        incarnation, or its token reappeared) drives its plant again; True if it had been lost."""
        if fid not in self.dead or not (new_incarnation or fid in self.returned):
            return False
        lost_at = self.dead.pop(fid)
        self.braked.discard(fid)
        self.returned.discard(fid)
        self.rejoins += 1
        why = f"{agent_proc(fid)} rejoined at tick {k} (t = {k * self.dt:.2f} s; lost at tick {lost_at}); " \
              "its commands drive its plant again"
        log.warning("%s", why)
        self.events.append(why)
        self.note(k, "rejoined", fid)
        return True

    # -- before tick 0 / after stop ----------------------------------------------------------
    def all_ready(self) -> bool:
        return self.expect <= self.alive and self.expect <= self.ready and self.expect_alive <= self.alive

    def missing(self) -> list[str]:
        """The processes tick 0 is still waiting for, sorted."""
        return sorted((self.expect - self.alive) | (self.expect - self.ready) | (self.expect_alive - self.alive))

    def others_alive(self) -> bool:
        """Whether an expected process still has its token (the world lingers until none has)."""
        return bool(self.alive & self.expect)

    # -- per tick ------------------------------------------------------------------------------
    def brake(self, q: np.ndarray, dq: np.ndarray,
              ob: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The safe behaviour's torque for a plant at ``(q, dq)`` among the obstacles ``ob``
        (:class:`world.brake.Brake`)."""
        return self.brake_law.torque(q, dq, ob)

    def override(self, fid: int, cmd: CmdMsg | None, k: int, exact: bool) -> Override | None:
        """Whether follower ``fid``'s plant gets the brake at tick ``k`` rather than ``cmd``, and why.

        ``exact`` (lockstep): commands are never too old (the world waited for them), so only a
        lost follower or one that never sent a command is braked.  Counts the brake ticks and
        tells the launcher (``lost`` on the bus) the first time the brake is applied to a lost one.
        """
        if fid in self.dead:
            self.brake_ticks += 1
            if fid not in self.braked:  # tell the launcher once the safe behaviour is in force
                self.braked.add(fid)
                self.node.ctl("lost", f"{agent_proc(fid)} lost at tick {self.dead[fid]}; brake applied from "
                              f"tick {k}", value=fid, seq=k)
            return "lost"
        if cmd is None or (not exact and k - cmd.hdr.seq > CMD_TIMEOUT_TICKS):
            # command watchdog (realtime): no command yet, or too old to hold -> brake
            self.watchdog_ticks += 1
            if cmd is not None and fid not in self.watchdogged:
                self.watchdogged.add(fid)
                self.note(k, "watchdog_on", fid)
            return "watchdog"
        if fid in self.watchdogged:
            self.watchdogged.discard(fid)
            self.note(k, "watchdog_off", fid)
        return None

    def waiting_for(self, fid: int) -> bool:
        """Whether lockstep still waits for ``fid``'s command (not for a lost follower)."""
        return fid not in self.dead

    def check_lockstep(self, k: int) -> None:
        """Lockstep: once the brake has been applied for at least one tick, abort the run."""
        if self.dead and self.brake_ticks:
            lost = ", ".join(agent_proc(f) for f in sorted(self.dead))
            raise Stop(f"lockstep run aborted at tick {k}: {lost} lost (liveliness token gone); "
                       f"safe behaviour (brake) applied to its plant", ABORTED_LOST)

    def summary(self) -> dict:
        """``summary["safe_behaviour"]`` of the run."""
        return {"lost": {str(f): k for f, k in self.dead.items()}, "brake_ticks": self.brake_ticks,
                "law": self.brake_law.law, "rejoins": self.rejoins, "watchdog_ticks": self.watchdog_ticks,
                # brake calls near a barrier (the barrier rows active) / those whose rows the box could not keep
                "brakes_near_barriers": self.brake_law.guarded, "brakes_rows_not_kept": self.brake_law.unkept}
