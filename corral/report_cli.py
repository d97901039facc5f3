"""``corral report DIR``: the paper's figures as PNGs and a markdown summary of a run.

Writes ``DIR/figures/``::

    fig2_paths.png       Fig. 2  paths, leaders' hull snapshots, obstacles, constraints
    fig3_errors.png      Fig. 3  containment error per follower
    fig4_cbf_vs_apf.png  Fig. 4  CBF vs APF over the windows (a)-(c) (with --apf DIR_APF)
    fig4_instants.png    Fig. 4  CBF vs APF at the instants (d)-(o) (with --apf DIR_APF)
    fig5_barriers.png    Fig. 5  s_k per barrier over time
    fig6_tracking.png    Fig. 6  tracking error of each filter variant (DIR and --compare DIRS)

and ``DIR/report.md`` with the numbers of ``summary.json``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

__all__ = ["main", "write_report"]

log = logging.getLogger("corral.report")


def write_report(run_dir: Path, apf_dir: Path | None = None, compare: list[Path] | None = None,
                 dpi: int = 130) -> dict[str, Path]:
    """Write the figures and ``report.md`` of ``run_dir``.

    Parameters
    ----------
    run_dir : Path
    apf_dir : Path or None
        An APF run of the same scenario for the side-by-side snapshot figure.
    compare : list of Path or None
        Other runs (filter variants) for Fig. 6 and the comparison table.
    dpi : int
        Resolution of the PNGs.

    Returns
    -------
    dict
        Figure name -> written path (and ``report`` -> report.md).
    """
    from corral.report.figures import (
        fig_barriers,
        fig_errors,
        fig_instants,
        fig_paths,
        fig_snapshots,
        fig_tracking,
        save,
    )
    from corral.report.load import load_run
    from corral.report.summary import markdown_report, row_of

    run = load_run(run_dir)
    figdir = run_dir / "figures"
    out: dict[str, Path] = {}
    captions: dict[str, str] = {}
    out["fig2_paths"] = save(fig_paths(run), figdir / "fig2_paths.png", dpi)
    captions["Fig. 2 - moving paths of the agents"] = "figures/fig2_paths.png"
    out["fig3_errors"] = save(fig_errors(run), figdir / "fig3_errors.png", dpi)
    captions["Fig. 3 - containment tracking error"] = "figures/fig3_errors.png"
    extra = []
    if apf_dir is not None:
        apf = load_run(apf_dir)
        if apf.filter != "apf":
            log.warning("%s was run with filter %s, not apf", apf_dir, apf.filter)
        out["fig4_cbf_vs_apf"] = save(fig_snapshots(run, apf), figdir / "fig4_cbf_vs_apf.png", dpi)
        captions["Fig. 4 - snapshots, CBF vs APF"] = "figures/fig4_cbf_vs_apf.png"
        out["fig4_instants"] = save(fig_instants(run, apf), figdir / "fig4_instants.png", dpi)
        captions["Fig. 4 (d)-(o) - CBF vs APF at single instants"] = "figures/fig4_instants.png"
        extra.append(row_of(apf))
    if run.series["s"].size:
        out["fig5_barriers"] = save(fig_barriers(run), figdir / "fig5_barriers.png", dpi)
        captions["Fig. 5 - values of s_k"] = "figures/fig5_barriers.png"
    others = [load_run(p) for p in (compare or [])]
    out["fig6_tracking"] = save(fig_tracking([run, *others]), figdir / "fig6_tracking.png", dpi)
    captions["Fig. 6 - tracking errors of the filter variants"] = "figures/fig6_tracking.png"
    extra += [row_of(o) for o in others]
    md = run_dir / "report.md"
    md.write_text(markdown_report(run, captions, extra))
    out["report"] = md
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral report", description="Paper-figure PNGs and report.md for a run.")
    p.add_argument("run_dir", help="run directory (with summary.json and timeseries.npz)")
    p.add_argument("--apf", metavar="DIR_APF", help="an APF run of the same scenario: Fig. 4 side by side")
    p.add_argument("--compare", nargs="*", default=[], metavar="DIR", help="other runs for Fig. 6 and the table")
    p.add_argument("--dpi", type=int, default=130, help="PNG resolution (default 130)")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    from corral.report.load import RunDirError

    try:
        out = write_report(Path(args.run_dir), Path(args.apf) if args.apf else None, [Path(p) for p in args.compare],
                           args.dpi)
    except RunDirError as exc:
        print(f"corral report: {exc}", file=sys.stderr)
        return 2
    for name, path in out.items():
        print(f"{name:<16} {path}")
    return 0
