"""Run directory outputs and the end-of-run summary table."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from wire.jsonsafe import json_safe

__all__ = ["write_run", "print_summary"]


def write_run(out: Path, summary: dict, series: dict[str, np.ndarray], scenario_path: Path | None) -> None:
    """Write summary.json, timeseries.npz and the resolved scenario copy into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(json_safe(summary), indent=2, sort_keys=True, allow_nan=False))
    tmp.replace(out / "summary.json")
    if series:
        np.savez_compressed(out / "timeseries.npz", **series)
    if scenario_path is not None and scenario_path.resolve() != (out / "scenario.toml").resolve():
        shutil.copyfile(scenario_path, out / "scenario.toml")


def _fmt(x: object, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def print_summary(summary: dict, console: Console | None = None) -> None:
    """The human summary: safety per barrier, containment, QP activity, timing."""
    console = console or Console()
    names = summary.get("barriers", [])
    per = summary["min_s"]["per_follower"]
    t = Table(title=f"min s_k per follower  (filter={summary.get('filter')}, barrier={summary.get('barrier')})")
    t.add_column("follower", justify="right")
    for name in names:
        t.add_column(name, justify="right")
    for fid, row in per.items():
        cells = []
        for name in names:
            v = row[name]
            cells.append(f"[red]{v:.3g}[/red]" if v <= 0 else f"{v:.3g}")
        t.add_row(fid, *cells)
    console.print(t)
    ce, qp, tm = summary["containment_error"], summary["qp"], summary["timing_us"]
    s = Table(title="run summary", show_header=False)
    s.add_column("metric")
    s.add_column("value", justify="right")
    rows = [
        ("violations (follower-barrier pairs with s <= 0)", summary["violations"]),
        ("min s overall", summary["min_s"]["overall"]),
        ("containment error final / mean / max", f"{_fmt(ce['final'])} / {_fmt(ce['mean'])} / {_fmt(ce['max'])}"),
        ("containment error with no barrier active: mean / max", f"{_fmt(ce['free_mean'])} / {_fmt(ce['free_max'])}"),
        ("containment lower bound (any safe controller) mean / max; excess mean",
         f"{_fmt(ce.get('bound_mean'))} / {_fmt(ce.get('bound_max'))}; {_fmt(ce.get('excess_mean'))}"),
        ("QP active fraction", qp["active_frac"]),
        ("QP solver calls / infeasible / fallbacks", f"{qp['solver_calls']} / {qp['infeasible']} / {qp['fallbacks']}"),
        ("largest applied torque component", summary["tau_max"]),
        ("control step p50 / p99 (us)", f"{_fmt(tm['control_step']['p50'])} / {_fmt(tm['control_step']['p99'])}"),
        ("QP solve p50 / p99 (us)", f"{_fmt(tm['qp_solve']['p50'])} / {_fmt(tm['qp_solve']['p99'])}"),
        ("steps / wall (s)", f"{summary['steps']} / {_fmt(summary['wall_s'])}"),
        ("digest", summary["digest"]),
    ]
    if "messages" in summary:
        m = summary["messages"]
        rows.append(("messages sent / delivered / dropped / rejected", f"{m.get('sent')} / {m.get('delivered')} / {m.get('dropped')} / {m.get('rejected')}"))
    if "deadline_misses" in summary:
        rows.append(("deadline misses", summary["deadline_misses"]))
    for k, v in rows:
        s.add_row(k, _fmt(v))
    console.print(s)
