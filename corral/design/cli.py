"""``corral design SCENARIO [--sigma S] [--lambda L] [--json] [--write OUT.toml]``.

All I/O of the design tool lives here; the computation is
:func:`corral.design.core.design`.  Exit codes: 0 done (whether or not the
gains are certified), 2 bad arguments or scenario (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import warnings
from pathlib import Path
from typing import Any

from wire.jsonsafe import json_safe

__all__ = ["main", "replace_gains"]

_TABLE = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\-\"]+)\s*\]\s*(#.*)?$")


def replace_gains(text: str, sigma: float, lam: float) -> str:
    """Replace ``sigma =`` and ``lambda =`` of the [control] table, keeping comments.

    Raises
    ------
    ValueError
        If the [control] table or one of the keys is missing.
    """
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if _TABLE.match(ln) and _TABLE.match(ln).group(1) == "control"), None)  # type: ignore[union-attr]
    if start is None:
        raise ValueError("no [control] table")
    end = next((i for i in range(start + 1, len(lines)) if re.match(r"^\s*\[", lines[i])), len(lines))
    done = set()
    for key, val in (("sigma", sigma), ("lambda", lam)):
        pat = re.compile(rf"^(\s*{key}\s*=\s*)([^#\r\n]*?)(\s*(?:#[^\r\n]*)?)(\r?\n?)$")
        for i in range(start + 1, end):
            mt = pat.match(lines[i])
            if mt:
                lines[i] = f"{mt.group(1)}{val:.10g}{mt.group(3)}{mt.group(4)}"
                done.add(key)
                break
    missing = {"sigma", "lambda"} - done
    if missing:
        raise ValueError(f"[control] has no {', '.join(sorted(missing))} line")
    return "".join(lines)


def _floor4(x: float | None) -> float | None:
    """Round a recommended gain down to 4 significant digits (smaller k keeps the certificate)."""
    if x is None or x <= 0:
        return x
    q = 10.0 ** (math.floor(math.log10(x)) - 3)
    return math.floor(x / q) * q if math.floor(x / q) * q > 0 else x


def _fmt(x: Any, nd: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return "inf" if math.isinf(x) else f"{x:.{nd}g}"
    return str(x)


def _print_human(r: dict[str, Any], written: str | None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console()
    t = Table(title=f"delays of {r['scenario'] or 'scenario'} ({r['followers']} followers, {r['delay_classes']} classes)")
    for col in ("class", "phi (bound)", "phi (sampled)", "gamma (bound)", "gamma (sampled)"):
        t.add_column(col, justify="right" if col != "class" else "left")
    for c in r["classes"]:
        t.add_row(c["name"], _fmt(c["phi"]), _fmt(c["phi_sampled"]), _fmt(c["gamma"]), _fmt(c["gamma_sampled"]))
    t.add_row("[b]max[/b]", _fmt(r["phi"]), _fmt(r["phi_sampled"]), _fmt(r["gamma"]), _fmt(r["gamma_sampled"]))
    con.print(t)
    if r["paper_conditions"]:
        t = Table(title="paper's conditions (Theorem 1, Appendix A) as printed")
        t.add_column("condition")
        t.add_column("feasible")
        t.add_column("reason", overflow="fold")
        for name, v in r["paper_conditions"].items():
            t.add_row(escape(name), _fmt(v["feasible"]), escape(v["reason"]))
        con.print(t)
    cert = r["certificate"]
    g, rec = r["gains"], r["recommended"]
    t = Table(title=f"LK certificate ({cert['method']}; LMI order {cert['lmi']['lmi_dim']}, {cert['lmi']['n_vars']} vars)")
    for col in ("gains", "sigma", "lambda", "certified", "max_phi [s]", "note"):
        t.add_column(col)
    t.add_row("given", _fmt(g["sigma"]), _fmt(g["lambda"]), _fmt(g["certified"]), _fmt(g["max_phi"]),
              f"max(sigma, lambda) * phi = {_fmt(g['k_phi'])} vs c* = {_fmt(cert['c_star'])}")
    t.add_row("recommended", _fmt(rec["sigma"]), _fmt(rec["lambda"]), _fmt(rec["sigma"] is not None),
              _fmt(rec["max_phi"]), f"margin {_fmt(rec['safety_factor'])} x phi, decay rate {_fmt(rec['alpha'])} 1/s")
    con.print(t)
    con.print(f"phi = {_fmt(r['phi'])} s, gamma = {_fmt(r['gamma'])}; {cert['n_solves']} LMI solves in "
              f"{r['solve_s']:.1f} s ({r['wall_s']:.1f} s total)")
    if written:
        con.print(f"wrote {written}")


def main(argv: list[str]) -> int:
    """Entry point of ``corral design``."""
    ap = argparse.ArgumentParser(prog="corral design", description="Certify control gains against the scenario's delays.")
    ap.add_argument("scenario")
    ap.add_argument("--sigma", type=float, default=None, help="override [control] sigma")
    ap.add_argument("--lambda", dest="lam", type=float, default=None, help="override [control] lambda")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--write", metavar="OUT.toml", default=None, help="copy of the scenario with certified gains")
    ap.add_argument("--safety-factor", type=float, default=2.0, help="recommended max_phi = factor * phi (default 2)")
    ap.add_argument("--rate-independent", action="store_true", help="certify for arbitrarily fast-varying delays")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper's printed conditions")
    ap.add_argument("--solver", default="auto", choices=["auto", "CLARABEL", "SCS"],
                    help="auto: Clarabel up to LMI order 60, SCS above")
    ap.add_argument("--rtol", type=float, default=1e-2, help="relative tolerance of the bisection on k*phi")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    for name in ("sigma", "lam"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            print(f"corral design: --{'lambda' if name == 'lam' else name} must be > 0", file=sys.stderr)
            return 2
    if not (math.isfinite(args.rtol) and 0 < args.rtol < 1):
        print("corral design: --rtol must be in (0, 1)", file=sys.stderr)
        return 2
    if not (math.isfinite(args.safety_factor) and args.safety_factor >= 1.0):
        print("corral design: --safety-factor must be >= 1", file=sys.stderr)
        return 2

    from wire.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    from .core import design

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = design(sc, args.sigma, args.lam, args.safety_factor, args.rate_independent, not args.no_paper,
                   rtol=args.rtol, solver=args.solver)
    written = None
    if args.write:
        g, rec = r["gains"], r["recommended"]
        s, l = (g["sigma"], g["lambda"]) if g["certified"] else (_floor4(rec["sigma"]), _floor4(rec["lambda"]))
        if s is None:
            print(f"{args.scenario}: control: no certified gains to write", file=sys.stderr)
            return 2
        try:
            text = Path(args.scenario).read_text()
            Path(args.write).write_text(replace_gains(text, s, l))
        except (OSError, ValueError) as exc:
            print(f"{args.write}: control: {exc}", file=sys.stderr)
            return 2
        written = args.write
        r["written"] = {"path": args.write, "sigma": s, "lambda": l}
    if args.json:
        print(json.dumps(json_safe(r), allow_nan=False))
    else:
        _print_human(r, written)
    return 0
