"""``corral check SCENARIO``: can the scenario's filter keep it safe?  Valid, impossible or unknown.

For the ``reference`` filter (the default) it prints the certificate of
``agent.safety.certificate.certify_scenario``: the parameter box it is certified for, the
tube radius rho with its gains and torque demand, and each follower's first plan (its rest
point in a haven); then the verdict with its reason.  Exit status 0 = valid, 1 = impossible,
3 = unknown, 2 = bad input.

For the torque-level filters (``ob-cbf`` and the baselines) it prints the derived margins of
``agent.safety.checks.check_scenario`` and every passage the inflated safe sets close; it can
only prove impossibility (exit 1), else 0.  ``--json`` prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from rich.console import Console
from rich.table import Table

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="corral check", description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--json", action="store_true", help="print the check as JSON")
    ap.add_argument("--filter", help="check for this filter instead of the file's (e.g. ob-cbf)")
    args = ap.parse_args(argv)
    from agent.safety.checks import check_scenario
    from wire.overrides import with_overrides
    from wire.scenario import ScenarioError, load_scenario

    try:
        sc = with_overrides(load_scenario(args.scenario), filter=args.filter)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    if sc.safety.filter == "reference":
        return _reference(sc, args.scenario, args.json)
    res = check_scenario(sc)
    if args.json:
        print(json.dumps(asdict(res), indent=2))
        return 1 if res.impossible else 0
    con = Console(width=140)
    t = Table(title=f"derived margins: {args.scenario}")
    t.add_column("margin")
    t.add_column("value", justify="right")
    for name, value in res.margins.items():
        t.add_row(name, f"{value:.4g}")
    con.print(t)
    if res.passages:
        p = Table(title=f"{len(res.passages)} passages closed by the inflated safe sets")
        for col in ("where", "t s", "gap", "needed"):
            p.add_column(col, justify="right" if col != "where" else "left")
        for pa in res.passages:
            p.add_row(pa.where, "static" if pa.t_s is None else f"{pa.t_s:.1f}", f"{pa.gap:.3g}", f"{pa.needed:.3g}")
        con.print(p)
    else:
        con.print("no passage is closed by the inflated safe sets")
    for note in res.notes:
        con.print(f"note: {note}")
    if res.impossible:
        con.print(f"[bold red]impossible[/]: {res.reason}")
        return 1
    con.print("[green]possible[/]: no reason found why a filter could not keep this scenario safe")
    return 0


EXIT = {"valid": 0, "impossible": 1, "unknown": 3}


def _reference(sc, source: str, as_json: bool) -> int:
    from agent.safety.certificate import certify_scenario

    cert = certify_scenario(sc)
    if as_json:
        print(json.dumps(cert.as_dict(), indent=2, default=float))
        return EXIT[cert.verdict]
    con = Console(width=140)
    t = Table(title=f"certificate of the reference filter: {source}")
    t.add_column("part")
    t.add_column("value", justify="left")
    t.add_row("parameter box", cert.box_source)
    for i, tube in enumerate(cert.tubes[:1]):
        if tube.ok:
            t.add_row("tube radius rho", f"{cert.rho:.4g}")
        else:
            t.add_row("barrier inflation", f"{cert.rho:.4g} (safety.reference.fallback_margin: uncertified runs only)")
        for name in ("s_max", "dq_max", "tau_demand", "sampled_gain"):
            value = getattr(tube, name, None)
            if value is not None:
                t.add_row(f"tube {name}", f"{value:.4g}")
        if tube.reasons:
            t.add_row("tube", "; ".join(tube.reasons))
    con.print(t)
    if cert.starts:
        s = Table(title="first plans (from rest at each start)")
        for col in ("follower", "verified", "rests at", "min clearance", "reason"):
            s.add_column(col)
        for st in cert.starts:
            s.add_row(str(st.follower), "yes" if st.ok else "no",
                      "" if st.rest_point is None else ", ".join(f"{x:.2f}" for x in st.rest_point),
                      "" if st.min_clearance is None else f"{st.min_clearance:.3g}", st.reason)
        con.print(s)
    for note in cert.notes:
        con.print(f"note: {note}")
    colour = {"valid": "green", "impossible": "bold red", "unknown": "yellow"}[cert.verdict]
    con.print(f"[{colour}]{cert.verdict}[/]: {cert.reason}")
    return EXIT[cert.verdict]


if __name__ == "__main__":
    sys.exit(main())
