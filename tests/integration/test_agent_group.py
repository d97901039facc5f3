"""A process hosting several followers (``corral agent --id 1 --id 2``) ends on a signal like one follower does."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_sigterm_reaches_every_follower_of_the_process(tmp_path) -> None:
    reports = tmp_path / "reports"
    argv = [sys.executable, "-m", "corral.cli", "agent", "--id", "1", "--id", "2", str(ROOT / "scenarios" / "paper.toml"),
            "--run-id", "grp", "--listen", "tcp/127.0.0.1:0", "--report-dir", str(reports), "--wait-timeout", "30"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        time.sleep(8.0)  # both followers set up (derived margins) and waiting for the world's start
        assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    text = out.decode(errors="replace")
    assert proc.returncode == 0, text
    assert "passing it to 2 followers" in text, text
    for aid in (1, 2):  # each follower took the abort on its own node and ended as it would alone
        assert f"agent-{aid}: abort from launcher" in text and f"agent-{aid}: exit 0 (aborted)" in text, text
