"""``corral compare DIR1 DIR2 ...``: several runs in one table and one set of plots.

Prints one rich table (filter, barrier, violations, min s, containment error
free/mean/max, QP active fraction, fallbacks, tau_max, step p50/p99, wall) and
writes to ``--out`` (default ``<parent of DIR1>/compare/``): ``compare.md``,
``compare.json``, ``tracking_error.png`` (Fig. 6), ``min_s.png`` (min over
followers and barriers over time), ``barriers.png`` (min s per barrier per run)
and, when one run is APF and another a CBF, ``cbf_vs_apf.png`` (Fig. 4).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main", "compare_runs"]

log = logging.getLogger("corral.compare")


def _plots(runs: list[Any], out: Path, dpi: int = 130) -> dict[str, Path]:
    from corral.report.figures import fig_snapshots, fig_tracking, plt, save

    written = {"tracking_error": save(fig_tracking(runs), out / "tracking_error.png", dpi)}
    fig, ax = plt.subplots(figsize=(8, 4))
    for n, run in enumerate(runs):
        S = run.series["s"]
        if S.size:
            ax.plot(run.series["t"], S.min(axis=(1, 2)), lw=1.1, color=plt.cm.tab10(n % 10), label=run.label)
    ax.axhline(0.0, color="tab:red", ls="--", lw=1)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("min over followers and barriers of s_k")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    written["min_s"] = save(fig, out / "min_s.png", dpi)
    names = runs[0].barriers
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(names) * max(1, len(runs)) / 2), 4))
    w = 0.8 / max(len(runs), 1)
    for n, run in enumerate(runs):
        per = run.summary.get("min_s", {}).get("per_follower", {})
        vals = [min((row.get(b, np.inf) for row in per.values()), default=np.nan) for b in names]
        ax.bar(np.arange(len(names)) + n * w, vals, width=w, color=plt.cm.tab10(n % 10), label=run.label)
    ax.axhline(0.0, color="tab:red", lw=1)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2, names, rotation=30, fontsize=8)
    ax.set_ylabel("min s over the run")
    ax.legend(fontsize=8)
    written["barriers"] = save(fig, out / "barriers.png", dpi)
    apf = [r for r in runs if r.filter == "apf"]
    cbf = [r for r in runs if r.filter.endswith("cbf")]
    if apf and cbf:
        written["cbf_vs_apf"] = save(fig_snapshots(cbf[0], apf[0]), out / "cbf_vs_apf.png", dpi)
    return written


def compare_runs(dirs: list[Path], out: Path, console: Any = None, dpi: int = 130) -> dict[str, Any]:
    """Table + plots of ``dirs``; returns ``{"rows": [...], "files": {...}}``.

    Parameters
    ----------
    dirs : list of Path
        Run directories.
    out : Path
        Output directory.
    console : rich.console.Console or None
    dpi : int
        Resolution of the PNGs.
    """
    from rich.console import Console
    from rich.table import Table

    from corral.report.load import load_run
    from corral.report.summary import COLUMNS, fmt, markdown_table, row_of

    runs = [load_run(d) for d in dirs]
    rows = [row_of(r) for r in runs]
    table = Table(title=f"corral compare ({len(runs)} runs)")
    for key, head in COLUMNS:
        table.add_column(head, justify="left" if key in ("run", "filter", "barrier") else "right", no_wrap=True)
    for r in rows:
        cells = [fmt(r.get(k)) for k, _ in COLUMNS]
        if r.get("violations"):
            cells[3] = f"[red]{cells[3]}[/red]"
        table.add_row(*cells)
    if console is None:
        console = Console()
        if not console.is_terminal:  # pipes and logs: do not squeeze 14 columns into 80
            console = Console(width=220)
    console.print(table)
    out.mkdir(parents=True, exist_ok=True)
    files = _plots(runs, out, dpi)
    (out / "compare.json").write_text(json.dumps(rows, indent=2, default=str))
    md = ["# corral compare", "", markdown_table(rows), "", *[f"![{k}]({p.name})" for k, p in files.items()], ""]
    (out / "compare.md").write_text("\n".join(md))
    files["compare.md"] = out / "compare.md"
    files["compare.json"] = out / "compare.json"
    return {"rows": rows, "files": files}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral compare", description="Compare runs in one table and one set of plots.")
    p.add_argument("dirs", nargs="+", help="run directories")
    p.add_argument("--out", help="output directory (default: <parent of the first dir>/compare)")
    p.add_argument("--dpi", type=int, default=130, help="PNG resolution (default 130)")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    from corral.report.load import RunDirError

    dirs = [Path(d) for d in args.dirs]
    out = Path(args.out) if args.out else dirs[0].resolve().parent / "compare"
    try:
        res = compare_runs(dirs, out, dpi=args.dpi)
    except RunDirError as exc:
        print(f"corral compare: {exc}", file=sys.stderr)
        return 2
    for name, path in res["files"].items():
        print(f"{name:<16} {path}")
    return 0
