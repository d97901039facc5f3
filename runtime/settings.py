"""The environment, read in one place, at start-up (never at import time).

Configuration order, for every option a node or the launcher takes:
**command line > environment > scenario > default**.  The command line and the
scenario are read by their own parsers; this module reads the ``CORRAL_*``
environment variables into one :class:`Settings` and resolves an option with
:func:`resolve`.

=============================  ==========================================================
variable                       meaning
=============================  ==========================================================
``CORRAL_CLOCK``               launcher: ``lockstep`` or ``realtime`` (``--clock``)
``CORRAL_SPEED``               launcher: realtime speed (``--speed``)
``CORRAL_TIMEOUT_S``           launcher: abort the run after this many wall seconds
``CORRAL_WAIT_TIMEOUT_S``      nodes: longest wait for one input (``--wait-timeout``)
``CORRAL_NODE_LOG_LEVEL``      launcher: log level of the child processes
``CORRAL_AGENT_NICE``          launcher, realtime: niceness of the agents (default 5)
``CORRAL_SWITCH_INTERVAL_S``   nodes: GIL switch interval (default 0.0002 s)
``CORRAL_INDIRECT``            nodes: Zenoh callbacks on the hand-off thread (``1``, default)
``CORRAL_QUIET``               nodes: quiet neighbour subscriptions (``1``, default)
``CORRAL_PROFILE``             nodes: comma-separated process names to run under cProfile
``CORRAL_PROFILE_DIR``         nodes: where the ``<proc>.prof`` files go (default ``.``)
``CORRAL_RECORDING_ID``        viewer: the shared Rerun recording id
=============================  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, TypeVar

__all__ = ["Settings", "resolve", "ENV"]

T = TypeVar("T")

#: environment variable -> Settings field
ENV = {
    "CORRAL_CLOCK": "clock", "CORRAL_SPEED": "speed", "CORRAL_TIMEOUT_S": "timeout_s",
    "CORRAL_WAIT_TIMEOUT_S": "wait_timeout_s", "CORRAL_NODE_LOG_LEVEL": "node_log_level",
    "CORRAL_AGENT_NICE": "agent_nice", "CORRAL_SWITCH_INTERVAL_S": "switch_interval_s",
    "CORRAL_INDIRECT": "indirect", "CORRAL_QUIET": "quiet", "CORRAL_PROFILE": "profile",
    "CORRAL_PROFILE_DIR": "profile_dir", "CORRAL_RECORDING_ID": "recording_id",
}


def _flag(text: str) -> bool:
    return text.strip() not in ("0", "false", "no", "off", "")


@dataclass(frozen=True)
class Settings:
    """What the environment says (``None``: not set, the next source decides)."""

    clock: str | None = None
    speed: float | None = None
    timeout_s: float | None = None
    wait_timeout_s: float | None = None
    node_log_level: str | None = None
    agent_nice: int | None = None
    switch_interval_s: float | None = None
    indirect: bool | None = None
    quiet: bool | None = None
    profile: tuple[str, ...] = ()
    profile_dir: str | None = None
    recording_id: str | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str]) -> Settings:
        """Parse the ``CORRAL_*`` variables of ``env``; a malformed value raises ValueError naming it."""
        conv: dict[str, Callable[[str], object]] = {
            "speed": float, "timeout_s": float, "wait_timeout_s": float, "switch_interval_s": float,
            "agent_nice": int, "indirect": _flag, "quiet": _flag,
            "profile": lambda v: tuple(x for x in v.split(",") if x),
        }
        values: dict[str, object] = {}
        for var, name in ENV.items():
            if var in env:
                try:
                    values[name] = conv.get(name, str)(env[var])
                except ValueError:
                    raise ValueError(f"{var}={env[var]!r}: not a valid {name}") from None
        return cls(**values)  # type: ignore[arg-type]


def resolve(cli: T | None, env: T | None, scenario: T | None, default: T) -> T:
    """The first of command line, environment, scenario that is set, else ``default``."""
    for value in (cli, env, scenario):
        if value is not None:
            return value
    return default
