"""The run's dataflow: which process puts, subscribes to and watches which key expressions.

One table for the whole run.  The loops declare their publishers and subscriptions from it
(:class:`agent.process.loop.AgentLoop`, :class:`world.loop.WorldLoop`,
:class:`world.leaders.LeaderLoop`, the launcher and the bus recorder), and the router's
access control is generated from it (:func:`runtime.acl.grants`), so what a process may do
on the bus and what it does are the same list.  Under ``corral/<run>/``:

=============  ==========================================================  ===========================================
process        puts                                                        subscribes to (tag)
=============  ==========================================================  ===========================================
``agent-<i>``  ``agent/<i>/state``, ``agent/<i>/cmd``, ``ctl/agent-<i>``,   ``world/tick`` (tick), ``ctl/world``,
               ``report/agent-<i>``                                        ``ctl/launcher`` (ctl), its in-neighbours'
                                                                           states (state)
``world``      ``world/tick``, ``ctl/world``, ``report/world``             ``agent/*/cmd`` (cmd), ``ctl/*`` (ctl)
``leaders``    ``leader/<l>/state`` (every leader hosted), ``ctl/leaders``, ``world/tick`` (tick), ``ctl/world``,
               ``report/leaders``                                          ``ctl/launcher`` (ctl)
``recorder``   nothing                                                     ``**`` (all)
``launcher``   ``ctl/launcher``                                            ``report/*`` (report), ``ctl/world`` (ctl)
=============  ==========================================================  ===========================================

Tokens and watches: every node but the launcher declares ``alive/<proc>``; the agents and the
world watch ``alive/*``, the leaders ``alive/world`` (tag ``alive``).  The *periodic* streams
(tick, states, commands) are the ones a realtime run drops rather than blocks when congested
(:meth:`runtime.node.Node.declare`).
"""

from __future__ import annotations

from dataclasses import dataclass

from wire.derived import in_neighbours
from wire.keys import Keys, agent_proc
from wire.scenario import Scenario

__all__ = ["Input", "Flow", "follower_flow", "world_flow", "leaders_flow", "recorder_flow", "launcher_flow",
           "dataflow", "LEADERS", "RECORDER", "LAUNCHER", "WORLD"]

WORLD = "world"
LEADERS = "leaders"  # the process hosting every leader
RECORDER = "recorder"
LAUNCHER = "launcher"


@dataclass(frozen=True)
class Input:
    """One subscription: a key expression and the tag its samples are handled under."""

    key: str
    tag: str


@dataclass(frozen=True)
class Flow:
    """What one process does on the bus.

    Attributes
    ----------
    puts : tuple of str
        The keys it publishes on (each a publisher declared before the start).
    subs : tuple of Input
        Its subscriptions.
    token : str or None
        Its liveliness token.
    watch : tuple of Input
        The liveliness tokens it watches.
    periodic : tuple of str
        Of ``puts``, the streams a realtime run drops rather than blocks when congested.
    """

    puts: tuple[str, ...] = ()
    subs: tuple[Input, ...] = ()
    token: str | None = None
    watch: tuple[Input, ...] = ()
    periodic: tuple[str, ...] = ()

    def keys(self, tag: str) -> list[str]:
        """The key expressions subscribed to under ``tag``."""
        return [i.key for i in self.subs if i.tag == tag]


def follower_flow(k: Keys, fid: int, inn: list[int], leaders: frozenset[int] | set[int]) -> Flow:
    """Follower ``fid`` with the in-neighbours ``inn`` (followers and leaders)."""
    p = agent_proc(fid)
    state, cmd = k.agent_state(fid), k.agent_cmd(fid)
    return Flow(puts=(state, cmd, k.ctl(p), k.report(p)),
                subs=(Input(k.tick, "tick"), Input(k.ctl(WORLD), "ctl"), Input(k.ctl(LAUNCHER), "ctl"),
                      *(Input(k.state_of(j, leaders), "state") for j in sorted(inn))),
                token=k.alive(p), watch=(Input(k.all_alive, "alive"),), periodic=(state, cmd))


def world_flow(k: Keys) -> Flow:
    """The world: the tick out, every command in."""
    return Flow(puts=(k.tick, k.ctl(WORLD), k.report(WORLD)),
                subs=(Input(k.all_cmds, "cmd"), Input(k.all_ctl, "ctl")),
                token=k.alive(WORLD), watch=(Input(k.all_alive, "alive"),), periodic=(k.tick,))


def leaders_flow(k: Keys, ids: list[int], proc: str = LEADERS) -> Flow:
    """A process ``proc`` hosting the leaders ``ids`` (the tick: lockstep's clock, realtime's slip)."""
    states = tuple(k.leader_state(i) for i in ids)
    return Flow(puts=(*states, k.ctl(proc), k.report(proc)),
                subs=(Input(k.tick, "tick"), Input(k.ctl(WORLD), "ctl"), Input(k.ctl(LAUNCHER), "ctl")),
                token=k.alive(proc), watch=(Input(k.alive(WORLD), "alive"),), periodic=states)


def recorder_flow(k: Keys) -> Flow:
    """The bus recorder: everything of the run, nothing out."""
    return Flow(subs=(Input(f"{k.root}/**", "all"),), token=k.alive(RECORDER))


def launcher_flow(k: Keys) -> Flow:
    """The launcher: the reports and the world's control messages; its own abort."""
    return Flow(puts=(k.ctl(LAUNCHER),), subs=(Input(k.all_reports, "report"), Input(k.ctl(WORLD), "ctl")))


def dataflow(sc: Scenario, run_id: str, recorder: bool = True, launcher: bool = True) -> dict[str, Flow]:
    """Process name -> :class:`Flow` for a run of ``sc`` (one ``leaders`` process hosts every leader)."""
    k = Keys(run_id)
    leaders = frozenset(sc.leader_ids)
    out = {agent_proc(fid): follower_flow(k, fid, inn, leaders) for fid, inn in in_neighbours(sc).items()}
    out[WORLD] = world_flow(k)
    out[LEADERS] = leaders_flow(k, list(sc.leader_ids))
    if recorder:
        out[RECORDER] = recorder_flow(k)
    if launcher:
        out[LAUNCHER] = launcher_flow(k)
    return out
