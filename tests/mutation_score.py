"""Mutation score per module from mutmut's result files (``mutants/**/*.py.meta``).

    .venv/bin/python tests/mutation_score.py [--mutants DIR ...] [--equivalent docs/testing.md]

Prints, per mutated module: killed, survived, timeout, no covering test, not run, and the score
killed / (killed + survived + no test) over the mutants that were run.  Timeouts count as killed
(the mutant changed the behaviour enough to hang a test), as mutmut does.  With ``--equivalent``,
mutants named in that file's "Equivalent mutants" list (``module.function__mutmut_N``, or a bare
``__mutmut_N`` after such a name for the same function) are left out of the denominator.

``--mutants`` may be given more than once (e.g. a full run's ``mutants/``, kept, then the
directory of a re-run of its survivors by name): a mutant's verdict is that of the last directory
that ran it.  (A re-run after a change of the test selection starts from no results, so the
full run's verdicts would otherwise be lost; the source is the same, so the names are.)
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter
from pathlib import Path

#: mutmut 3's exit codes (mutmut.stats): 1/3 killed, 0 survived, 5/33 no test covers it, 24/36/152/255
#: timeout, -9/-11 killed by a signal, 37 caught by the type checker, 34 skipped, None not run
KILLED, NO_TESTS = {1, 3, 36, -24, 24, 152, 255, 37, -11, -9}, {5, 33}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", action="append", help="a mutants directory (default mutants/); repeatable")
    ap.add_argument("--equivalent", help="a file naming the equivalent mutants")
    args = ap.parse_args()
    equivalent = set()
    if args.equivalent:
        text = Path(args.equivalent).read_text()
        # only the list under "Equivalent mutants", up to the next paragraph that says otherwise
        start = text.find("Equivalent mutants")
        end = text.find("Not equivalent", start)
        # a bare `__mutmut_N` after a full name is another mutant of the same function
        prefix = ""
        for m in re.finditer(r"([\w.ǁ]*)__mutmut_(\d+)", text[start:end if end > 0 else None]):
            prefix = m.group(1) or prefix
            equivalent.add(f"{prefix}__mutmut_{m.group(2)}")
    print(f"{'module':24} {'killed':>7} {'survived':>8} {'no test':>7} {'equiv':>5} {'not run':>7} {'score':>7}")
    merged: dict[str, dict[str, int | None]] = {}
    for root in args.mutants or ["mutants"]:
        for meta in sorted(Path(root).rglob("*.py.meta")):
            module = str(meta.relative_to(root))[: -len(".py.meta")].replace("/", ".")
            into = merged.setdefault(module, {})
            for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
                if code is not None or name not in into:
                    into[name] = code
    for module, codes in sorted(merged.items()):
        c: Counter[str] = Counter()
        for name, code in codes.items():
            if name in equivalent:
                c["equiv"] += 1
            elif code is None or code == 34:
                c["not run"] += 1
            elif code in KILLED:
                c["killed"] += 1
            elif code in NO_TESTS:
                c["no test"] += 1
            else:
                c["survived"] += 1
        run = c["killed"] + c["survived"] + c["no test"]
        score = f"{100.0 * c['killed'] / run:.1f} %" if run else "-"  # 253 / 254 is not 100 %
        print(f"{module:24} {c['killed']:7} {c['survived']:8} {c['no test']:7} {c['equiv']:5} {c['not run']:7} {score:>7}")


if __name__ == "__main__":
    main()
