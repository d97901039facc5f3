"""In-process runs of small scenarios: safety, containment, determinism, bounded estimates."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest

from corral.inproc import Swarm, run_inproc
from wire.scenario import Scenario, load_scenario

CROSSING = Path(__file__).resolve().parents[1] / "data" / "crossing.toml"
ROOT = Path(__file__).resolve().parents[2]


def crossing(**safety: object) -> Scenario:
    sc = load_scenario(CROSSING)
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety)) if safety else sc


@pytest.fixture(scope="module")
def ob_cbf_run() -> dict:
    return run_inproc(crossing()).summary


def test_ob_cbf_keeps_every_barrier_positive(ob_cbf_run: dict) -> None:
    assert ob_cbf_run["violations"] == 0
    assert ob_cbf_run["min_s"]["overall"] > 0.5  # a real clearance, not a graze
    assert ob_cbf_run["qp"]["fallbacks"] == 0
    assert ob_cbf_run["tau_max"] <= 60.0 + 1e-9


def test_without_filter_the_obstacle_is_hit() -> None:
    summary = run_inproc(crossing(filter="none")).summary
    assert summary["violations"] >= 2
    assert summary["min_s"]["per_follower"]["1"]["rock"] < 0


def test_same_seed_same_digest_different_seed_different_digest() -> None:
    sc = crossing()
    short = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=3.0))
    a = run_inproc(short).summary["digest"]
    b = run_inproc(short).summary["digest"]
    c = run_inproc(msgspec.structs.replace(short, run=msgspec.structs.replace(short.run, seed=4))).summary["digest"]
    assert a == b
    assert a != c


def test_estimates_stay_bounded_through_the_obstacle_passage() -> None:
    swarm = Swarm(crossing())
    theta0 = np.array([c.theta_hat for c in swarm.controllers])
    for _ in range(2000):
        swarm.step()
        for c in swarm.controllers:  # (the box holds by projection; the velocity observer has no such guard)
            assert np.all(np.isfinite(c.theta_hat))
            assert np.all(np.isfinite(c.v_hat)) and np.abs(c.v_hat).max() < 50.0
    # the estimates did adapt during the passage
    assert np.abs(np.array([c.theta_hat for c in swarm.controllers]) - theta0).max() > 1e-3
    # the filter really was active during the passage (otherwise this test proves nothing)
    assert swarm.metrics.modes["qp"] > 100


def test_containment_error_converges_without_obstacles() -> None:
    sc = crossing(filter="none")
    sc = msgspec.structs.replace(sc, obstacle=[], constraint=[], run=msgspec.structs.replace(sc.run, duration_s=15.0))
    series = run_inproc(sc).series
    err = series["err"]
    assert err[0].max() > 0.2
    # leaders move at constant velocity: the error dynamics (21) converge (H = 0)
    assert err[-1].max() < 5e-3


def test_cli_writes_summary_with_contract_keys(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "corral.cli", "run", str(CROSSING), "--transport", "inproc", "--out", str(out),
         "--duration", "2", "--filter", "n-cbf", "--quiet"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    for key in ("final", "mean", "max"):
        assert isinstance(s["containment_error"][key], float)
    assert set(s["min_s"]["per_follower"]) == {"1", "2"}
    assert set(s["min_s"]["per_follower"]["1"]) == {"rock", "x<=14"}
    for key in ("solves", "active_frac", "infeasible", "fallbacks"):
        assert key in s["qp"]
    for key in ("control_step", "qp_solve"):
        assert {"p50", "p99"} <= set(s["timing_us"][key])
    assert s["steps"] == 200 and s["filter"] == "n-cbf"
    assert isinstance(s["wall_s"], float) and len(s["digest"]) == 32 and "tau_max" in s
    assert (out / "scenario.toml").exists() and (out / "timeseries.npz").exists()


@pytest.mark.parametrize("filt", ["r-cbf", pytest.param("gp-cbf", marks=pytest.mark.slow)])
def test_baseline_cbfs_keep_the_crossing_safe(filt: str) -> None:
    summary = run_inproc(crossing(filter=filt)).summary
    assert summary["violations"] == 0, summary["violating_pairs"]
    assert summary["qp"]["fallbacks"] == 0
    assert summary["containment_error"]["max"] < 20.0  # it still tracks: no runaway


def test_nominal_cbf_violates_the_half_plane() -> None:
    """N-CBF trusts the nominal model; with the true inertia it crosses x <= 14 (cf. Fig. 5)."""
    summary = run_inproc(crossing(filter="n-cbf")).summary
    assert summary["violations"] >= 1


def test_an_uncertified_scenario_stops_before_its_first_tick_unless_asked(tmp_path: Path) -> None:
    """The paper's box does not certify: exit 2 with the reason on one line, no run; --uncertified runs."""
    out = tmp_path / "refused"
    cmd = [sys.executable, "-m", "corral.cli", "run", str(ROOT / "scenarios" / "paper.toml"), "--transport", "inproc",
           "--duration", "0.2", "--quiet", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("corral:")]
    assert len(lines) == 1 and "not certified (unknown)" in lines[0] and "--uncertified" in lines[0]
    assert not (out / "summary.json").exists() and json.loads((out / "certificate.json").read_text())["verdict"] == "unknown"
    r = subprocess.run(cmd + ["--uncertified"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["violations"] == 0
