"""corral report / corral compare: the PNGs exist and are not blank, the markdown carries the numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from corral.compare_cli import main as compare_main
from corral.report.figures import snapshot_instants, snapshot_windows
from corral.report_cli import main as report_main

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "scenarios" / "paper.toml"


def _run(out: Path, filt: str, duration: float = 2.5) -> Path:
    """A short in-process run written like ``corral run`` writes it (no viewer sinks: fast)."""
    import msgspec

    from corral.inproc import run_inproc
    from corral.output import write_run
    from wire.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=duration),
                                 safety=msgspec.structs.replace(sc.safety, filter=filt))
    res = run_inproc(sc)
    write_run(out, res.summary, res.series, SCENARIO)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("runs")
    return {f: _run(base / f, f) for f in ("ob-cbf", "apf", "r-cbf")}


def assert_not_blank(png: Path) -> None:
    import matplotlib.image as mpimg

    assert png.is_file() and png.stat().st_size > 5000, png
    img = mpimg.imread(png)[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 200
    flat = img.reshape(-1, 3)
    # a plot: many distinct colours, and a fair share of non-background pixels
    rgb = (flat * 255).astype(np.uint32)
    assert len(np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])) > 50, png
    assert float(flat.std()) > 0.05, png
    assert (np.abs(flat - flat.mean(axis=0)).sum(axis=1) > 0.3).mean() > 0.01, png


@pytest.mark.slow
def test_report_writes_paper_figures(runs, capsys) -> None:
    d = runs["ob-cbf"]
    assert report_main([str(d), "--apf", str(runs["apf"]), "--compare", str(runs["r-cbf"]), "--dpi", "70"]) == 0
    for name in ("fig2_paths", "fig3_errors", "fig4_cbf_vs_apf", "fig4_instants", "fig5_barriers", "fig6_tracking"):
        assert_not_blank(d / "figures" / f"{name}.png")
    md = (d / "report.md").read_text()
    summary = json.loads((d / "summary.json").read_text())
    assert f"**violations** (follower-barrier pairs with s <= 0): **{summary['violations']}**" in md
    assert f"{summary['min_s']['overall']:.4g}" in md
    assert f"{summary['containment_error']['max']:.4g}" in md
    for name in summary["barriers"]:
        assert f"| {name} |" in md
    assert "figures/fig4_cbf_vs_apf.png" in md and "| r-cbf |" in md and "| apf |" in md


@pytest.mark.slow
def test_report_without_apf_skips_fig4(runs, tmp_path: Path) -> None:
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(runs["apf"], d)
    assert report_main([str(d), "--dpi", "70"]) == 0
    assert not (d / "figures" / "fig4_cbf_vs_apf.png").exists()
    assert not (d / "figures" / "fig4_instants.png").exists()
    assert_not_blank(d / "figures" / "fig6_tracking.png")


def test_report_rejects_a_non_run_dir(tmp_path: Path, capsys) -> None:
    assert report_main([str(tmp_path)]) == 2
    assert "summary.json" in capsys.readouterr().err


@pytest.mark.slow
def test_compare_table_and_plots(runs, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cmp"
    dirs = [str(runs[f]) for f in ("ob-cbf", "r-cbf", "apf")]
    assert compare_main([*dirs, "--out", str(out), "--dpi", "70"]) == 0
    text = capsys.readouterr().out
    for f in ("ob-cbf", "r-cbf", "apf"):
        assert f in text
    assert "violations" in text and "step p99 us" in text
    for name in ("tracking_error", "min_s", "barriers", "cbf_vs_apf"):
        assert_not_blank(out / f"{name}.png")
    rows = json.loads((out / "compare.json").read_text())
    assert [r["filter"] for r in rows] == ["ob-cbf", "r-cbf", "apf"]
    s0 = json.loads((runs["ob-cbf"] / "summary.json").read_text())
    assert rows[0]["min_s"] == s0["min_s"]["overall"] and rows[0]["wall_s"] == s0["wall_s"]


@pytest.mark.slow
def test_compare_default_out_is_next_to_the_first_run(runs) -> None:
    assert compare_main([str(runs["ob-cbf"]), str(runs["r-cbf"]), "--dpi", "70"]) == 0
    assert (runs["ob-cbf"].parent / "compare" / "compare.md").is_file()


def test_snapshot_windows() -> None:
    assert snapshot_windows(900.0) == [(10.0, 106.0), (297.0, 439.0), (551.0, 691.0)]
    assert snapshot_windows(200.0) == [(10.0, 106.0)]
    w = snapshot_windows(6.0)
    assert len(w) == 3 and w[0][0] == 0.0 and w[-1][1] == 6.0
    assert snapshot_instants(900.0)[:4] == [170.0, 180.0, 190.0, 215.0] and len(snapshot_instants(900.0)) == 12
    assert snapshot_instants(200.0) == [170.0, 180.0, 190.0]
    assert snapshot_instants(8.0) == [2.0, 4.0, 6.0, 8.0]


@pytest.mark.slow
def test_paper_window_a_end_to_end(tmp_path: Path) -> None:
    """110 s of the paper scenario (window (a) of Fig. 4, ob1 near t = 81 s): run, report, replay."""
    import subprocess
    import sys

    dirs = {}
    for filt in ("ob-cbf", "apf"):
        dirs[filt] = tmp_path / filt
        subprocess.run([sys.executable, "-m", "corral.cli", "run", str(SCENARIO), "--duration", "110", "--transport", "inproc", "--filter",
                        filt, "--out", str(dirs[filt]), "--quiet"], check=True, cwd=ROOT, timeout=1800)
    assert report_main([str(dirs["ob-cbf"]), "--apf", str(dirs["apf"])]) == 0
    for name in ("fig2_paths", "fig3_errors", "fig4_cbf_vs_apf", "fig4_instants", "fig5_barriers", "fig6_tracking"):
        assert_not_blank(dirs["ob-cbf"] / "figures" / f"{name}.png")
    from corral.replay_cli import main as replay_main

    assert replay_main([str(dirs["ob-cbf"] / "recording.mcap")]) == 0
    assert (dirs["ob-cbf"] / "recording.rrd").stat().st_size > 100_000


@pytest.mark.slow
def test_an_older_scenario_copy_still_gives_the_geometry(runs, tmp_path: Path) -> None:
    """A run's scenario.toml that today's checks reject (written by an older corral) is read for the figures."""
    import shutil

    from corral.report.load import load_run
    from wire.scenario import ScenarioError, load_scenario

    d = tmp_path / "old"
    shutil.copytree(runs["ob-cbf"], d)
    toml = d / "scenario.toml"
    toml.write_text(toml.read_text().replace("duration_s = 900.0", "duration_s = 0.001"))
    with pytest.raises(ScenarioError):
        load_scenario(toml)
    run = load_run(d)
    assert run.scenario is not None and len(run.scenario.obstacle) == 6 and len(run.scenario.constraint) == 2
