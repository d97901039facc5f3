"""corral.soak.inject.rss_mb: a process's own (anonymous) memory, not the shared pages it maps."""

from __future__ import annotations

import mmap
import os

import numpy as np

from corral.soak.inject import rss_mb

MB = 1 << 20


def _vm_rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        return next(int(x.split()[1]) for x in f if x.startswith("VmRSS:")) / 1024.0


def test_private_memory_counts_and_shared_memory_does_not() -> None:
    pid = os.getpid()
    a0 = rss_mb(pid)
    assert a0 is not None and a0 > 0.0
    own = np.ones(64 * MB // 8)  # 64 MB of private pages, touched
    a1 = rss_mb(pid)
    assert a1 is not None and a1 - a0 >= 56.0
    v1 = _vm_rss_mb()
    shm = mmap.mmap(-1, 64 * MB, flags=mmap.MAP_SHARED)  # like a /dev/shm segment another process made
    shm.write(b"\x01" * (64 * MB))  # every page touched: resident
    a2, v2 = rss_mb(pid), _vm_rss_mb()
    assert v2 - v1 >= 56.0  # VmRSS counts the shared pages (the control)
    assert a2 is not None and abs(a2 - a1) < 8.0  # the anonymous RSS does not
    shm.close()
    del own


def test_a_process_that_is_gone_has_no_rss() -> None:
    assert rss_mb(2**22 + 12345) is None
