"""``corral check``: exit status, the margins table, passages, impossible scenarios, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from corral.check_cli import main

CROSSING = Path(__file__).resolve().parents[1] / "data" / "crossing.toml"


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
    ok.write_text(CERTIFIABLE)
    assert main([str(ok)]) == 0
    out = capsys.readouterr().out
    assert "tube radius rho" in out and "valid" in out
    fast = tmp_path / "fast.toml"
    fast.write_text(CERTIFIABLE.replace("[[leader]]", "[safety.reference]\nv_max = 500.0\na_max = 5000.0\n\n[[leader]]", 1))
    assert main([str(fast)]) == 3
    assert "unknown" in capsys.readouterr().out
    assert main([str(ok), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["verdict"] == "valid" and res["rho"] > 0 and res["starts"][0]["ok"]


CERTIFIABLE = """
name = "certifiable"
[run]
duration_s = 20.0
control_period_s = 0.02
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
param_bounds = [[0.9, 1.1], [-0.05, 0.05], [-0.05, 0.05]]
[control]
sigma = 0.5
lambda = 0.5
K = 5.0
Xi = 0.05
tau_max = 30.0
[[leader]]
id = 11
position = ["0.2*t", "0"]
[[follower]]
id = 1
q0 = [0.0, 0.0]
[[delay_class]]
edges = [[11, 1]]
delay_s = "0.1"
[[obstacle]]
id = 1
position = ["10", "8"]
radius = 2.0
"""


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(CROSSING.read_text().replace('ecbf_alpha = [1.0, 0.25]', 'ecbf_alpha = [1.0, 2.0]'))
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "safety.ecbf_alpha" in err and "complex poles" in err
