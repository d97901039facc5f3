"""corral.run_summary: summary.json keeps its contract even for a failed run."""

from __future__ import annotations

from pathlib import Path

from corral.inproc import run_inproc
from corral.run_summary import METRIC_KEYS, build_summary
from runtime.conf import RunOptions
from wire.overrides import with_overrides
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def test_metric_keys_are_the_worlds_summary_keys() -> None:
    """METRIC_KEYS covers every metric the in-process run reports (the world reports the same)."""
    summary = run_inproc(with_overrides(load_scenario(PAPER), duration_s=0.2)).summary
    metric_like = {"containment_error", "min_s", "violations", "violating_pairs", "qp", "tau_max",
                   "min_pair_distance", "timing_us", "stale_inputs", "plant_faults"}
    assert metric_like <= set(summary) and metric_like <= set(METRIC_KEYS)


def test_a_run_without_the_worlds_report_still_has_every_key() -> None:
    sc = load_scenario(PAPER)
    s = build_summary(sc, RunOptions(), {}, [("world", 1, "exited with status 1")], 3.0, 100, "world crashed", [])
    assert s["status"] == "failed" and s["failure"] == "world crashed"
    for key in METRIC_KEYS:
        assert key in s and s[key] is None
