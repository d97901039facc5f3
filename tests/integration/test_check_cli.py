"""``corral check``: exit status, the margins table, passages, impossible scenarios, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from corral.check_cli import main

CROSSING = Path(__file__).resolve().parents[1] / "data" / "crossing.toml"
REFERENCE = Path(__file__).resolve().parents[1] / "data" / "reference.toml"


def test_paper_prints_margins_and_passages(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios/paper.toml", "--filter", "ob-cbf"]) == 0
    out = capsys.readouterr().out
    assert "observer_bound_N_max" in out and "standoff_max_units" in out
    assert "ob2 / q1<=106" in out and "possible" in out


def test_json_has_the_interface_fields(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios/squeeze.toml", "--json", "--filter", "ob-cbf"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"margins", "passages", "impossible", "reason"}
    # the piston's top at t = 120 s: -19.5 - 20 e^-6 + 30, beyond the wall y = 10
    gap = 10.0 - (-19.5 - 20.0 * math.exp(-6.0) + 30.0)
    assert res["passages"][0]["where"].startswith("piston / y<=10")
    assert res["passages"][0]["gap"] == pytest.approx(gap, abs=1e-3) and res["passages"][0]["t_s"] == pytest.approx(120.0)


def test_impossible_scenario_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "inside.toml"
    bad.write_text(CROSSING.read_text().replace("q0 = [0.0, 0.3]", "q0 = [8.0, 0.3]"))
    assert main([str(bad), "--filter", "ob-cbf"]) == 1
    assert "impossible" in capsys.readouterr().out
    assert main([str(bad), "--filter", "reference"]) == 1  # the certificate: the same bound, the same verdict
    assert "impossible" in capsys.readouterr().out


def test_the_reference_certificate_answers_both_ways(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """valid (exit 0) with its rho and first plans; unknown (exit 3) naming the reason; JSON fields."""
    ok = tmp_path / "ok.toml"
    ok.write_text(REFERENCE.read_text())
    assert main([str(ok)]) == 0
    out = capsys.readouterr().out
    assert "tube radius rho" in out and "valid" in out
    fast = tmp_path / "fast.toml"
    fast.write_text(REFERENCE.read_text().replace('filter = "reference"', 'filter = "reference"\n[safety.reference]\nv_max = 500.0\na_max = 5000.0', 1))
    assert main([str(fast)]) == 3
    assert "unknown" in capsys.readouterr().out
    assert main([str(ok), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["verdict"] == "valid" and res["rho"] > 0 and res["starts"][0]["ok"]

