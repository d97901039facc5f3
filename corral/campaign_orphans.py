"""Imported by the campaign's fork server: it gets SIGTERM when the campaign process dies.

The workers of a campaign are forked from the fork server, not from the campaign
process, so ``PR_SET_PDEATHSIG`` has to hold at both steps: this module's import
sets it for the fork server (``set_forkserver_preload``), :func:`die_with_parent`
runs again in each worker (the setting is cleared on fork).  A killed campaign
leaves no simulations running on a shared machine.
"""

from __future__ import annotations

from .processes import die_with_parent

__all__ = ["die_with_parent"]

die_with_parent()
