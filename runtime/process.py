"""The edge of a node process: the environment, the GIL switch interval, the bus it opens.

Every node's ``main`` calls :func:`prepare_process` once (after parsing its command line)
and opens its bus with :func:`node_bus` in a ``with`` block; a test passes its own bus
instead, which the test then owns.
"""

from __future__ import annotations

import contextlib
import sys
from typing import ContextManager, Mapping

from .bus import Bus, open_bus
from .conf import NodeConf
from .settings import Settings

__all__ = ["prepare_process", "node_bus", "SWITCH_INTERVAL_S"]

#: GIL switch interval of node processes: the default 5 ms would delay every hand-off from Zenoh's threads
SWITCH_INTERVAL_S = 0.0002


def prepare_process(environ: Mapping[str, str]) -> Settings | None:
    """Read the environment (None, with a one-line error on stderr, if a variable is malformed)
    and set the process's GIL switch interval."""
    try:
        env = Settings.from_env(environ)
    except ValueError as exc:
        print(f"corral: {exc}", file=sys.stderr)
        return None
    sys.setswitchinterval(env.switch_interval_s or SWITCH_INTERVAL_S)
    return env


def node_bus(conf: NodeConf, env: Settings, bus: Bus | None = None) -> ContextManager[Bus]:
    """``bus`` itself (the caller keeps it), or a Zenoh session for ``conf.bus`` closed on exit."""
    if bus is not None:
        return contextlib.nullcontext(bus)
    return open_bus(conf.bus, indirect=env.indirect is not False)
