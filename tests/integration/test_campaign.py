"""``corral campaign``: rows equal independent runs, crashes become rows, bad input exits 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest

from corral.campaign import Job, campaign_record, error_row, row_of, run_all, run_one
from corral.generate import generate_toml
from corral.inproc import run_inproc
from wire.scenario import load_scenario

CROSSING = Path(__file__).resolve().parents[1] / "data" / "crossing.toml"


def corral(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "corral.cli", *argv], capture_output=True, text=True, timeout=timeout)


def independent_summary(path: Path, duration_s: float, filter: str | None = None) -> dict:
    sc = load_scenario(path)
    run = msgspec.structs.replace(sc.run, duration_s=duration_s)
    safety = sc.safety if filter is None else msgspec.structs.replace(sc.safety, filter=filter)
    return run_inproc(msgspec.structs.replace(sc, run=run, safety=safety)).summary


@pytest.mark.slow
def test_two_generated_scenarios_rows_match_independent_runs(tmp_path: Path) -> None:
    out = tmp_path / "camp"
    proc = corral("campaign", "--generate", "2", "--seed", "8", "--duration", "4", "--transport", "inproc",
                  "--out", str(out), "--jobs", "2")
    assert proc.returncode in (0, 1), proc.stderr
    record = json.loads((out / "campaign.json").read_text())
    rows = record["scenarios"]
    assert [Path(r["file"]).name for r in rows] == ["gen-0008.toml", "gen-0009.toml"]
    assert "gen-0008.toml" in proc.stdout and "violated" in proc.stdout  # the table and the summary line
    violated = 0
    for seed, row in zip((8, 9), rows):
        path = out / "scenarios" / f"gen-{seed:04d}.toml"
        assert path.read_text() == generate_toml(seed, 4.0)
        ref = independent_summary(path, 4.0)
        assert row["seed"] == seed and row["error"] is None
        assert row["min_s"] == ref["min_s"]["overall"]
        assert row["violations"] == ref["violations"]
        assert row["containment_error"] == ref["containment_error"]["mean"]
        assert row["infeasible"] == ref["qp"]["infeasible"]
        assert row["slack"] == ref["qp"]["modes"].get("slack", 0)
        assert row["followers"] == len(load_scenario(path).follower)
        assert set(row) >= {"file", "seed", "min_s", "violations", "containment_error", "infeasible", "slack", "impossible", "reason"}
        run_summary = json.loads((out / "runs" / f"gen-{seed:04d}" / "summary.json").read_text())
        assert run_summary["digest"] == ref["digest"]
        violated += ref["violations"] > 0
    assert record["violation_rate"] == violated / 2


@pytest.mark.slow
def test_files_with_a_filter_and_the_exit_status(tmp_path: Path) -> None:
    # crossing.toml: the default filter keeps every s > 0 (tests/test_inproc.py), no filter hits the rock
    safe = corral("campaign", str(CROSSING), "--duration", "14", "--out", str(tmp_path / "safe"), "--quiet")
    assert safe.returncode == 0, safe.stderr
    hit = corral("campaign", str(CROSSING), str(CROSSING), "--duration", "14", "--filter", "none",
                 "--out", str(tmp_path / "hit"), "--quiet")
    assert hit.returncode == 1, hit.stderr
    rows = json.loads((tmp_path / "hit" / "campaign.json").read_text())["scenarios"]
    ref = independent_summary(CROSSING, 14.0, filter="none")
    assert ref["violations"] > 0
    assert [r["violations"] for r in rows] == [ref["violations"]] * 2
    assert sorted(p.name for p in (tmp_path / "hit" / "runs").iterdir()) == ["001-crossing", "crossing"]
    assert json.loads((tmp_path / "hit" / "campaign.json").read_text())["violation_rate"] == 1.0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["nope.toml"], "nope.toml: cannot read"),
        (["--generate", "2", "--transport", "zenoh"], "--transport"),
        ([], "nothing to run"),
        (["--generate", "1", "--duration", "0"], "--duration"),
        (["--generate", "1", "--filter", "magic"], "--filter"),
        (["--generate", "1", "--jobs", "0"], "--jobs"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, argv: list[str], needle: str) -> None:
    proc = corral("campaign", *argv, "--out", str(tmp_path / "c"), timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and needle in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "c" / "campaign.json").exists()


def test_a_bad_scenario_file_names_its_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(CROSSING.read_text().replace("radius = 1.5", "radius = -1.5"))
    proc = corral("campaign", str(CROSSING), str(bad), "--out", str(tmp_path / "c"), timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"corral campaign: {bad}: obstacle[0].radius: must be > 0, got -1.5"


def _dies_on_the_second(job: Job, progress: object = None) -> dict:
    """A worker whose process dies (no exception, no result) on job 1."""
    if job.index == 1:
        os._exit(3)
    return run_one(job, progress)


@pytest.mark.slow
def test_a_dying_worker_is_an_error_row_and_the_rest_still_run(tmp_path: Path) -> None:
    jobs = [Job(i, str(CROSSING), str(tmp_path / f"r{i}"), duration_s=1.0) for i in range(3)]
    rows = run_all(jobs, 2, worker=_dies_on_the_second)
    assert [r["error"] is None for r in rows] == [True, False, True]
    assert "died" in rows[1]["error"] and rows[1]["file"] == str(CROSSING) and rows[1]["violations"] is None
    assert rows[0]["violations"] == rows[2]["violations"] == independent_summary(CROSSING, 1.0)["violations"]


def test_a_raising_worker_is_an_error_row(tmp_path: Path) -> None:
    row = run_one(Job(0, str(tmp_path / "missing.toml"), str(tmp_path / "r")))
    assert row["error"].startswith("ScenarioError: ") and "cannot read" in row["error"]
    assert row["min_s"] is None and row["violations"] is None


def test_rates_count_scenarios_not_pairs_and_leave_out_errors_and_impossible() -> None:
    def row(file: str, violations: int, impossible: bool | None) -> dict:
        return {"file": file, "violations": violations, "impossible": impossible, "error": None}

    rows = [row("a", 3, False), row("b", 0, False), row("c", 1, True), row("d", 0, None),
            error_row(Job(4, "e", "r"), "boom")]
    rec = campaign_record(rows, filter_name=None, duration_s=10.0, wall_s=1.0)
    assert rec["violation_rate"] == 2 / 4  # a and c of the four that ran
    assert rec["violation_rate_possible"] == 1 / 3  # a of a, b, d
    assert rec["violated"] == ["a", "c"] and rec["impossible"] == ["c"] and rec["errors"] == ["e"]


def test_violation_details_agree_with_the_recorded_safety_values() -> None:
    from corral.campaign_why import violation_details

    sc = load_scenario(CROSSING)
    sc = msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, filter="none"))
    result = run_inproc(sc)
    names = result.summary["barriers"]
    details = violation_details(sc, result.series, names, sc.control.tau_max)
    assert {d["pair"] for d in details} == set(result.summary["violating_pairs"])
    s, t = result.series["s"], result.series["t"]
    for d in details:
        fid, barrier = d["pair"].split(":")
        i, j = sc.follower_ids.index(int(fid)), names.index(barrier)
        # the first recorded tick with s <= 0, and the depth from s = |q - p|^2 - r^2 (the controller's own values)
        assert d["t_s"] == t[np.argmax(s[:, i, j] <= 0)]
        if j < len(sc.obstacle):
            r = sc.obstacle[j].radius
            assert d["depth"] == pytest.approx(r - np.sqrt(max(s[:, i, j].min() + r * r, 0.0)), abs=1e-9)
        assert d["filter_active_before"] is False and "never bound" in d["mechanism"]


def test_an_impossible_scenario_is_run_named_and_does_not_fail_the_campaign(tmp_path: Path) -> None:
    inside = tmp_path / "inside.toml"  # follower 1 starts inside the rock (r = 1.5 at (8, 0)): no filter can help
    inside.write_text(CROSSING.read_text().replace("q0 = [0.0, 0.3]", "q0 = [8.0, 0.3]"))
    proc = corral("campaign", str(inside), "--duration", "2", "--out", str(tmp_path / "c"))
    record = json.loads((tmp_path / "c" / "campaign.json").read_text())
    (row,) = record["scenarios"]
    assert row["impossible"] is True and "starts inside" in row["reason"]
    assert row["violations"] >= 1 and row["min_s"] < 0  # it was still run
    assert record["impossible"] == [str(inside)] and record["violation_rate_possible"] is None
    assert f"impossible {inside}" in proc.stdout
    assert proc.returncode == 0, proc.stderr


def test_row_columns_come_from_the_right_summary_keys() -> None:
    # distinct numbers for every key, so a column read from the wrong key shows
    summary = {
        "min_s": {"overall": -0.5}, "violations": 3, "violating_pairs": ["1:rock", "2:rock", "2:x<=14"],
        "containment_error": {"mean": 1.25, "max": 7.5, "final": 0.1},
        "qp": {"infeasible": 11, "fallbacks": 4, "modes": {"qp": 100, "slack": 7, "brake": 4, "nominal": 50}},
        "wall_s": 2.0,
    }
    row = row_of("f.toml", load_scenario(CROSSING), summary, False, "")
    assert (row["min_s"], row["violations"], row["containment_error"], row["containment_error_max"]) == (-0.5, 3, 1.25, 7.5)
    assert (row["infeasible"], row["slack"], row["fallbacks"]) == (11, 7, 4)
    assert (row["seed"], row["model"], row["followers"]) == (3, "planar2", 2)
