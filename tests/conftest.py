"""Shared fixtures: scenario paths and small scenario builders."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"


@pytest.fixture
def paper_path() -> Path:
    return PAPER


@pytest.fixture
def paper_text() -> str:
    return PAPER.read_text()
