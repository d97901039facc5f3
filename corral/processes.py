"""A run's child processes: start each in its own group, watch it, stop it with escalation.

Children start in their own sessions (so a signal reaches the whole process
group, interpreters and whatever they spawned) with ``PR_SET_PDEATHSIG``, so they
die with the launcher even if it is killed without a chance to clean up.  Stopping
is bounded at every step: ``abort`` on the bus, a grace period to report and
exit, SIGTERM, then SIGKILL (:func:`shutdown`).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Callable

__all__ = ["Child", "shutdown", "die_with_parent", "GRACE_S", "TERM_S"]

log = logging.getLogger("corral.launcher")

GRACE_S = 5.0  # after abort: time for children to report and exit before SIGTERM
TERM_S = 3.0  # after SIGTERM, before SIGKILL


def die_with_parent() -> None:
    """``preexec_fn``: the child gets SIGTERM when its parent dies (PR_SET_PDEATHSIG), even a
    SIGKILLed parent; the setting survives exec, so it holds for ``ip netns exec`` too."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class Child:
    """One child process and its log."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    log_file: IO[bytes] | None = None
    rc: int | None = None
    ended_at: float = 0.0

    nice: int = 0
    members: tuple[str, ...] = ()  # the nodes a process hosting several followers runs (their reports' names)
    env: dict[str, str] | None = None  # variables added to the launcher's environment for this child

    def start(self) -> None:
        self.log_file = open(self.log_path, "wb")
        nice = self.nice

        def pre() -> None:
            die_with_parent()
            if nice:
                os.nice(nice)

        env = None if self.env is None else {**os.environ, **self.env}
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self.log_file, env=env,
                                     stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=pre)

    def poll(self) -> int | None:
        if self.rc is None and self.proc is not None:
            self.rc = self.proc.poll()
            if self.rc is not None:
                self.ended_at = time.monotonic()
        return self.rc

    def signal_group(self, sig: int) -> None:
        if self.proc is not None and self.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def cause(self) -> str:
        rc = self.rc
        if rc is None:
            return "still running"
        if rc < 0:
            return f"killed by {signal.Signals(-rc).name}"
        last = ""
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if " ERROR " in ln or "Error" in ln]
            last = lines[-1].split(": ", 1)[-1] if lines else ""
        except OSError:
            pass
        return f"exited with status {rc}" + (f" ({last})" if last else "")



def shutdown(kids: list[Child], abort: Callable[[], None], pump: Callable[[], None], grace_s: float = GRACE_S) -> None:
    """Abort on the bus, then SIGTERM, then SIGKILL, each with a bounded wait.

    ``abort()`` publishes the abort; ``pump()`` handles at most one bus message (waiting
    briefly), so that reports keep arriving while the children wind down; ``grace_s``: how long
    they may take to exit by themselves before SIGTERM (0 for a service that only stops on a signal).
    """
    try:
        abort()
    except Exception as exc:  # whatever the bus says, the signals below must still be sent
        log.warning("abort on the bus failed (%s); escalating with signals", exc)
    for sig, wait_s in ((None, grace_s), (signal.SIGTERM, TERM_S), (signal.SIGKILL, TERM_S)):
        if sig is not None:
            for c in kids:
                c.signal_group(sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(c.poll() is None for c in kids):
            pump()
        if all(c.poll() is not None for c in kids):
            return
