"""Imported by the campaign's fork server: it gets SIGTERM when the campaign process dies.

The workers of a campaign are forked from the fork server, not from the campaign
process, so ``PR_SET_PDEATHSIG`` has to hold at both steps: this module's import
sets it for the fork server (``set_forkserver_preload``), :func:`die_with_parent`
runs again in each worker (the setting is cleared on fork).  A killed campaign
leaves no simulations running on a shared machine.
"""

from __future__ import annotations

import ctypes
import signal

__all__ = ["die_with_parent"]


def die_with_parent() -> None:
    """SIGTERM this process when its parent dies (Linux; a no-op where prctl is missing)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


die_with_parent()
