"""Where a Rerun recording goes besides its file: a spawned viewer or one at a URL.

:func:`viewer_sinks` is the part of :class:`corral.viz.RerunSink` that talks to the
network: it spawns or finds the viewer once and returns the sinks a recording stream
sets (the file first), and the URL it streams to (None: the file only).  A new stream
of the same recording (:meth:`RerunSink._rotate`) takes the same sinks again from
:func:`sinks_for`.
"""

from __future__ import annotations

import logging
import shutil
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_URL", "viewer_sinks", "sinks_for"]

log = logging.getLogger("corral.viz")

#: where ``rerun`` listens by default (``GrpcSink()`` without a URL)
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"


def _wait_reachable(url: str, timeout_s: float) -> bool:
    """Poll :func:`_reachable` until it succeeds or ``timeout_s`` passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        if _reachable(url, 0.2):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


def _reachable(url: str, timeout_s: float = 0.5) -> bool:
    """Whether a TCP connection to the host:port of a Rerun gRPC URL succeeds."""
    import socket
    from urllib.parse import urlparse

    u = urlparse(url.replace("rerun+", "", 1))
    port = u.port or (443 if u.scheme == "https" else 9876)
    try:
        with socket.create_connection((u.hostname or "127.0.0.1", port), timeout=timeout_s):
            return True
    except OSError:
        return False


def sinks_for(rr: Any, path: Path, live_url: str | None) -> list[Any]:
    """The file sink at ``path`` and, if it streams, the gRPC sink to ``live_url``."""
    sinks: list[Any] = [rr.FileSink(str(path))]
    if live_url is not None:
        sinks.append(rr.GrpcSink() if live_url == DEFAULT_URL else rr.GrpcSink(live_url))
    return sinks


def viewer_sinks(rr: Any, rec: Any, path: Path, viewer: str, url: str | None) -> tuple[list[Any], str | None]:
    """The sinks of ``rec`` for ``viewer`` (none, spawn, connect) and the URL it streams to (None: file only).

    A viewer that cannot be spawned or reached is a warning, never an error: the file is kept.
    """
    live_url: str | None = None
    if viewer == "spawn":
        try:
            # `rerun` of this venv even when its bin/ is not on PATH
            exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
            rr.spawn(connect=False, executable_path=exe if Path(exe).exists() else None, recording=rec)
            spawned = True
        except Exception as exc:
            log.warning("could not spawn a Rerun viewer (%s); writing %s only", str(exc).splitlines()[0], path)
            spawned = False
        if spawned and _wait_reachable(DEFAULT_URL, 1.0):  # rr.spawn already waited for the port
            live_url = DEFAULT_URL
        elif spawned:  # no display, crashed viewer: keep the file
            log.warning("the spawned Rerun viewer did not come up; writing %s only", path)
    elif viewer == "connect":
        if _reachable(url or DEFAULT_URL):
            live_url = url or DEFAULT_URL
        else:
            log.warning("no Rerun viewer at %s; writing %s only", url or DEFAULT_URL, path)
    elif viewer != "none":
        raise ValueError(f"viewer must be spawn, connect or none, got {viewer!r}")
    return sinks_for(rr, path, live_url), live_url
