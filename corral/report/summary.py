"""Numbers of a run for tables and markdown: one flat row per run."""

from __future__ import annotations

from typing import Any

import numpy as np

from .load import RunData, label_of

__all__ = ["row_of", "COLUMNS", "fmt", "markdown_report", "markdown_table"]

#: (key, header) of the comparison table
COLUMNS: tuple[tuple[str, str], ...] = (
    ("run", "run"),
    ("filter", "filter"),
    ("barrier", "barrier"),
    ("violations", "violations"),
    ("min_s", "min s"),
    ("err_free_mean", "err free mean"),
    ("err_mean", "err mean"),
    ("err_max", "err max"),
    ("qp_active_frac", "QP active"),
    ("fallbacks", "fallbacks"),
    ("tau_max", "tau_max"),
    ("step_p50_us", "step p50 us"),
    ("step_p99_us", "step p99 us"),
    ("wall_s", "wall s"),
)


def row_of(run: RunData) -> dict[str, Any]:
    """The comparison row of ``run`` (missing numbers are None)."""
    s = run.summary
    ce = s.get("containment_error", {})
    qp = s.get("qp", {})
    step = s.get("timing_us", {}).get("control_step", {})
    return {
        "run": run.path.name,
        "label": label_of(run),
        "filter": run.filter,
        "barrier": run.barrier,
        "violations": s.get("violations"),
        "min_s": s.get("min_s", {}).get("overall"),
        "err_free_mean": ce.get("free_mean"),
        "err_mean": ce.get("mean"),
        "err_max": ce.get("max"),
        "err_final": ce.get("final"),
        "qp_active_frac": qp.get("active_frac"),
        "fallbacks": qp.get("fallbacks"),
        "tau_max": s.get("tau_max"),
        "step_p50_us": step.get("p50"),
        "step_p99_us": step.get("p99"),
        "wall_s": s.get("wall_s"),
        "duration_s": s.get("duration_s"),
    }


def fmt(x: Any, digits: int = 4) -> str:
    """Compact text of a table cell."""
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return str(x)
        return f"{x:.{digits}g}"
    return str(x)


def markdown_table(rows: list[dict[str, Any]], columns: tuple[tuple[str, str], ...] = COLUMNS) -> str:
    """A GitHub-markdown table of ``rows``."""
    head = "| " + " | ".join(h for _, h in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(fmt(r.get(k)) for k, _ in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def markdown_report(run: RunData, figures: dict[str, str], extra_rows: list[dict[str, Any]] | None = None) -> str:
    """``report.md`` of a run: headline numbers, per-barrier minima, figure links.

    Parameters
    ----------
    run : RunData
    figures : dict
        Caption -> relative PNG path.
    extra_rows : list or None
        Rows of other runs for the comparison table (APF, filter variants).
    """
    s = run.summary
    r = row_of(run)
    names = run.barriers
    per = s.get("min_s", {}).get("per_follower", {})
    lines = [
        f"# Run report: {run.path.name}",
        "",
        f"- filter **{r['filter']}**, barrier **{r['barrier']}**, transport {s.get('transport', '?')}, "
        f"seed {s.get('seed', '?')}, {fmt(r['duration_s'])} s simulated in {fmt(r['wall_s'])} s wall "
        f"({s.get('steps', '?')} steps), digest `{s.get('digest', '?')}`",
        f"- **violations** (follower-barrier pairs with s <= 0): **{r['violations']}**"
        + (f" ({', '.join(s.get('violating_pairs', []))})" if s.get("violating_pairs") else ""),
        f"- min s overall: {fmt(r['min_s'])}",
        f"- containment error final / mean / max: {fmt(r['err_final'])} / {fmt(r['err_mean'])} / {fmt(r['err_max'])}",
        f"- containment error with no barrier active (after the transient): mean {fmt(r['err_free_mean'])}, "
        f"max {fmt(s.get('containment_error', {}).get('free_max'))}",
        f"- QP active fraction {fmt(r['qp_active_frac'])}, solver calls {s.get('qp', {}).get('solver_calls', '-')}, "
        f"infeasible {s.get('qp', {}).get('infeasible', '-')}, fallbacks {r['fallbacks']}",
        f"- largest torque component {fmt(r['tau_max'])}; control step p50 / p99 {fmt(r['step_p50_us'])} / "
        f"{fmt(r['step_p99_us'])} us; QP solve p50 / p99 "
        f"{fmt(s.get('timing_us', {}).get('qp_solve', {}).get('p50'))} / "
        f"{fmt(s.get('timing_us', {}).get('qp_solve', {}).get('p99'))} us",
        "",
        "## Minimum of s_k over the run (per barrier, min over followers)",
        "",
        "| barrier | min s | follower |",
        "|---|---|---|",
    ]
    for name in names:
        vals = {fid: row.get(name) for fid, row in per.items() if row.get(name) is not None}
        if vals:
            fid = min(vals, key=lambda k: vals[k])
            flag = " **violated**" if vals[fid] <= 0 else ""
            lines.append(f"| {name} | {fmt(vals[fid])}{flag} | F{fid} |")
    if extra_rows:
        lines += ["", "## Compared runs", "", markdown_table([r, *extra_rows])]
    lines += ["", "## Figures", ""]
    for caption, rel in figures.items():
        lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    return "\n".join(lines) + "\n"
