#!/usr/bin/env python3
"""Set up the virtual environment and run corral: needs only python3 >= 3.11.

    python3 bootstrap.py demo   # install, then run the paper scenario
    python3 bootstrap.py test   # install, then run the test suite (extra args go to pytest)
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PY = VENV / "bin" / "python"


def ensure_env() -> None:
    if sys.version_info < (3, 11):
        sys.exit("corral needs Python >= 3.11")
    if not PY.exists():
        subprocess.check_call([sys.executable, "-m", "venv", str(VENV)])
    stamp = VENV / ".corral-stamp"
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == digest:
        return
    pip = [str(PY), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    subprocess.check_call(pip + ["--upgrade", "pip"])
    subprocess.check_call(pip + ["-e", f"{ROOT}[test]"])
    stamp.write_text(digest)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test", "setup"):
        print(__doc__)
        return 2
    ensure_env()
    os.chdir(ROOT)
    if argv[0] == "setup":
        return 0
    if argv[0] == "demo":
        corral = VENV / "bin" / "corral"
        # the paper's parameter box holds near-singular inertias on which the tube certificate does not
        # close (`corral check scenarios/paper.toml` says so): the demo asks to run it uncertified
        return subprocess.call([str(corral), "run", "scenarios/paper.toml", "--out", "runs/paper", "--uncertified",
                                *argv[1:]])
    return subprocess.call([str(PY), "-m", "pytest", *argv[1:]])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
