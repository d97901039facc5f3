"""A soak's report: ``DIR/soak.md`` (per fault and per invariant), ``DIR/soak.png`` and the terminal table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .verdict import RECOVERY_ERR, Evidence, rss_growth

__all__ = ["print_table", "write_markdown", "write_plot"]


def _f(x: object, fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt) if isinstance(x, float) else str(x)


def _fault_lines(rows: list[dict]) -> list[str]:
    head = ("kind", "target", "start s", "end s", "detected", "min s during", "min s after",
            f"recovery s (err < {RECOVERY_ERR})", "misses during")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append("| " + " | ".join([r["kind"], r["target"], _f(r["t_start"]), _f(r["t_end"]),
                                      "yes" if r["detected"] else "**NO**", _f(r["min_s_during"]),
                                      _f(r["min_s_after"]), _f(r["recovery_s"]), str(r["misses_during"])]) + " |")
    return out


def write_markdown(path: Path, doc: dict, ev: Evidence) -> None:
    """``soak.md``: the run, every fault, every invariant, RSS growth per process."""
    lines = [f"# Soak of {doc['scenario']}", "",
             f"{doc['duration_s']:g} s simulated, clock {doc['clock']}, seed {doc['seed']}, nemeses "
             f"{','.join(doc['nemeses'])}; run status **{doc['run_status']}**"
             + (f" ({doc['run_failure']})" if doc.get("run_failure") else ""), "",
             "## Faults", ""] + _fault_lines(doc["faults"]) + ["", "## Invariants", "", "| invariant | ok |", "|---|---|"]
    lines += [f"| {name} | {'yes' if ok else '**NO**'} |" for name, ok in doc["invariants"].items()]
    if doc["violations"]:
        lines += ["", "Violations:", ""] + [f"* {v}" for v in doc["violations"]]
    lines += ["", "## Memory (RSS growth from the first fault to the end, MB)", "", "| process | growth MB |", "|---|---|"]
    lines += [f"| {name} | {g:.1f} |" for name, g in sorted(rss_growth(ev.rss, ev.rss_from_wall).items())]
    lines += ["", "## Recording segments", "", "| file | messages | complete | nonfinite (garbage) |", "|---|---|---|---|"]
    lines += [f"| {s['path']} | {s['messages']} | {s['complete']} | {s['nonfinite']} |" for s in ev.segments]
    path.write_text("\n".join(lines) + "\n")


def write_plot(path: Path, ev: Evidence) -> None:
    """``soak.png``: min s, containment error and deadline misses over time, fault windows shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    if ev.t.size:
        axes[0].plot(ev.t, ev.s.reshape(len(ev.t), -1).min(axis=1), lw=0.8)
        axes[1].semilogy(ev.t, np.maximum(ev.err.max(axis=1), 1e-6), lw=0.8)
    axes[1].axhline(RECOVERY_ERR, color="k", ls=":", lw=0.8)
    secs = sorted(set(ev.per_s.get("stale", {})) | set(ev.per_s.get("world_miss", {})))
    axes[2].bar(secs, [ev.per_s.get("stale", {}).get(s, 0) + ev.per_s.get("world_miss", {}).get(s, 0) for s in secs],
                width=1.0, align="edge")
    colours = {}
    cmap = plt.get_cmap("tab20")
    for f in ev.faults:
        c = colours.setdefault(f.kind, cmap(len(colours) % 20))
        for ax in axes:
            ax.axvspan(f.t_start, f.t_end, color=c, alpha=0.25, lw=0)
        axes[0].text(f.t_start, 1.0, f.kind, transform=axes[0].get_xaxis_transform(), fontsize=6, rotation=90,
                     va="top")
    axes[0].set_ylabel("min s")
    axes[1].set_ylabel("max containment error")
    axes[2].set_ylabel("deadline misses / s")
    axes[2].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def print_table(doc: dict) -> None:
    """The faults and the invariants as rich tables on stdout."""
    from rich.console import Console
    from rich.table import Table

    con = Console()
    t = Table(title=f"soak: {len(doc['faults'])} faults")
    for col in ("kind", "target", "start", "end", "detected", "min s during", "min s after", "recovery s", "misses"):
        t.add_column(col)
    for r in doc["faults"]:
        t.add_row(r["kind"], r["target"], _f(r["t_start"]), _f(r["t_end"]),
                  "[green]yes" if r["detected"] else "[red]NO", _f(r["min_s_during"]), _f(r["min_s_after"]),
                  _f(r["recovery_s"]), str(r["misses_during"]))
    con.print(t)
    inv = Table(title="invariants")
    inv.add_column("invariant")
    inv.add_column("ok")
    for name, ok in doc["invariants"].items():
        inv.add_row(name, "[green]yes" if ok else "[red]NO")
    con.print(inv)
    for v in doc["violations"]:
        con.print(f"[red]violation[/red] {v}")
