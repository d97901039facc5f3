"""Zenoh key expressions of one corral run.

All keys of a run live under ``corral/<run_id>/``::

    corral/<run>/agent/<id>/state     follower state (q, dq, v_hat)      StateMsg
    corral/<run>/agent/<id>/cmd       follower torque command             CmdMsg
    corral/<run>/leader/<id>/state    leader state (q, dq, v = dq)        StateMsg
    corral/<run>/world/tick           world measurement broadcast         TickMsg
    corral/<run>/ctl/<proc>           lifecycle messages of process proc CtlMsg
    corral/<run>/report/<proc>        end-of-run report of process proc   ReportMsg
    corral/<run>/alive/<proc>         liveliness token of process proc

Process names: ``world``, ``leaders`` (or ``leader-<id>``), ``agent-<id>``, ``launcher``.
"""

from __future__ import annotations

import re

__all__ = ["Keys", "agent_proc", "check_run_id", "group_proc", "key_matches"]

_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_run_id(run_id: str) -> str:
    """``run_id`` if it is a valid single key chunk, else ValueError."""
    if not _RUN_ID.match(run_id):
        raise ValueError(f"run id {run_id!r}: use 1-64 letters, digits, '_' or '-'")
    return run_id


def key_matches(expr: str, key: str) -> bool:
    """Whether the concrete ``key`` is in the key expression ``expr`` (Zenoh's ``*`` = one chunk,
    ``**`` = any number of chunks, including none)."""

    def match(e: list[str], k: list[str]) -> bool:
        if not e:
            return not k
        if e[0] == "**":
            return any(match(e[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (e[0] == "*" or e[0] == k[0]) and match(e[1:], k[1:])

    return match(expr.split("/"), key.split("/"))


def agent_proc(agent_id: int) -> str:
    """Process name of follower ``agent_id``."""
    return f"agent-{agent_id}"


def group_proc(ids: list[int]) -> str:
    """The name of a process hosting several followers (its log; each follower's node keeps ``agent-<id>``)."""
    return f"agents-{ids[0]}-{ids[-1]}"


class Keys:
    """Key expressions of the run ``run_id``."""

    def __init__(self, run_id: str) -> None:
        self.run_id = check_run_id(run_id)
        self.root = f"corral/{run_id}"

    def agent_state(self, agent_id: int | str) -> str:
        return f"{self.root}/agent/{agent_id}/state"

    def agent_cmd(self, agent_id: int | str) -> str:
        return f"{self.root}/agent/{agent_id}/cmd"

    def leader_state(self, leader_id: int | str) -> str:
        return f"{self.root}/leader/{leader_id}/state"

    def state_of(self, agent_id: int, leader_ids: frozenset[int] | set[int]) -> str:
        """State key of a follower or a leader."""
        return self.leader_state(agent_id) if agent_id in leader_ids else self.agent_state(agent_id)

    @property
    def tick(self) -> str:
        return f"{self.root}/world/tick"

    def ctl(self, proc: str) -> str:
        return f"{self.root}/ctl/{proc}"

    def report(self, proc: str) -> str:
        return f"{self.root}/report/{proc}"

    def alive(self, proc: str) -> str:
        return f"{self.root}/alive/{proc}"

    @property
    def all_cmds(self) -> str:
        return f"{self.root}/agent/*/cmd"

    @property
    def all_ctl(self) -> str:
        return f"{self.root}/ctl/*"

    @property
    def all_reports(self) -> str:
        return f"{self.root}/report/*"

    @property
    def all_alive(self) -> str:
        return f"{self.root}/alive/*"

    @staticmethod
    def last_chunk(key: str) -> str:
        """The process name of a ``ctl``/``report``/``alive`` key."""
        return key.rsplit("/", 1)[-1]
