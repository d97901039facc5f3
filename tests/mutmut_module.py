"""Run mutmut on one module of the core with only the tests that module needs.

    .venv/bin/python tests/mutmut_module.py PROFILE run [NAME ...]     # mutate, run
    .venv/bin/python tests/mutmut_module.py PROFILE results            # list the survivors
    .venv/bin/python tests/mutmut_module.py PROFILE show NAME          # one mutant's diff
    .venv/bin/python tests/mutmut_module.py PROFILE score              # tests/mutation_score.py on it
    .venv/bin/python tests/mutmut_module.py PROFILE check TEST NAME ...  # does TEST kill these mutants?

Why a wrapper: mutmut 3 reads one ``[tool.mutmut]`` (from ``pyproject.toml`` in the working
directory) and runs, for each mutant, every selected test that calls the mutated function.  With
one selection for the whole core, a surviving ``wire.scenario._validate`` mutant ran every test
that loads a scenario (the QP's, the controller's, the world's: 10-25 s each on this machine),
and a controller mutant ran the closed-loop filter tests (20 s).  Each profile here mutates one
module with its own, narrower selection, in its own copy of the tree under
``build/mutmut/PROFILE/`` (ignored by git; its ``mutants/`` holds mutmut's results, so the
profiles' runs neither share nor reset each other's results).  The copy is refreshed from the
work tree before every command, so a re-run sees the current tests and source.

The commands run under ``nice -n 19`` with ``--max-children 1`` (the machine is shared).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the directories the tests import or read (the packages, the scenario files, the tests)
TREE = ["wire", "netem", "runtime", "plant", "agent", "world", "corral", "scenarios", "tests"]
U = "tests/unit"

#: profile -> (the module mutated, the tests selected for it, extra pytest arguments of the selection)
PROFILES: dict[str, tuple[str, list[str]]] = {
    # the QP alone: its unit tests (PIQP against cvxpy/Clarabel) and the non-finite inputs;
    # test_filters.py (closed loops through every filter, 5-20 s a test) is left to the suite
    "qp": ("plant/qp.py", [f"{U}/plant/test_qp.py", f"{U}/plant/test_qp_slack.py", f"{U}/plant/test_qp_solve.py",
                           f"{U}/agent/law/test_non_finite.py"]),
    # the controller: the control law written out, its held history and pair states, the
    # non-finite inputs, the float path of d = 2 against the general law; not the closed-loop
    # filter tests
    "controller": ("agent/law/controller.py", [f"{U}/agent/law/test_control_law.py", f"{U}/agent/safety/test_uncertainty.py",
                                           f"{U}/agent/law/test_non_finite.py", f"{U}/agent/law/test_controller_sequence.py",
                                           f"{U}/agent/law/test_control_fast.py::test_step2_is_the_reference_step"]),
    # the scenario loader: its own tests only, without the one that starts `corral check` as a
    # subprocess (2 s; the same message is checked in-process by the others)
    "scenario": ("wire/scenario.py", [f"{U}/wire/test_scenario.py", f"{U}/wire/test_scenario_rules.py",
                                      f"{U}/wire/test_expr.py",
                                      f"--deselect={U}/wire/test_scenario.py::test_cli_bad_scenario_exits_2_one_line"]),
    # the wire codec: its own tests
    "codec": ("wire/codec.py", [f"{U}/wire/test_wire_codec.py"]),
    # netem's links: the link and inbox tests and the netem tests that drive links (schedules,
    # faults, the receiver-side delay line); not the world's rejoin test
    "link": ("netem/link.py", [f"{U}/netem/test_link.py", f"{U}/netem/test_schedule.py", f"{U}/netem/test_faults.py",
                               f"{U}/netem/test_netem_node.py"]),
    # the uncertainty models (observer, GP residual, R-CBF rows): their own tests and the
    # observer's; not the closed-loop filter tests
    "uncertainty": ("agent/safety/uncertainty.py", [f"{U}/agent/safety/test_uncertainty.py", f"{U}/agent/law/test_observer.py"]),
}


def _mutmut_section(module: str, selection: list[str]) -> str:
    # JSON arrays of strings are TOML arrays
    return "\n".join([
        "[tool.mutmut]",
        f"source_paths = {json.dumps([module])}",
        f"pytest_add_cli_args_test_selection = {json.dumps(selection)}",
        f"also_copy = {json.dumps(TREE)}",
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-x", "-W", "ignore"]',
        "",
    ])


def refresh(profile: str) -> Path:
    """Copy the work tree into ``build/mutmut/PROFILE`` with that profile's ``[tool.mutmut]``."""
    module, selection = PROFILES[profile]
    work = ROOT / "build" / "mutmut" / profile
    work.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    for name in TREE:
        shutil.rmtree(work / name, ignore_errors=True)
        shutil.copytree(ROOT / name, work / name, ignore=ignore)
    text = (ROOT / "pyproject.toml").read_text()
    # replace the whole-core [tool.mutmut] table (the last table of the file, or up to the next one)
    text = re.sub(r"(?ms)^\[tool\.mutmut\]\n.*?(?=^\[|\Z)", lambda _: _mutmut_section(module, selection), text)
    (work / "pyproject.toml").write_text(text)
    return work


def check(profile: str, test: str, names: list[str]) -> int:
    """Run one test file of the work tree against each named mutant of the profile's last run.

    For survivors and the tests written for them after the run: the file is copied into that
    run's ``mutants/`` tree (where mutmut's trampolines pick the mutant named by
    ``MUTANT_UNDER_TEST``), its results are not written to mutmut's; prints killed/survived.
    """
    mutants = ROOT / "build" / "mutmut" / profile / "mutants"
    (mutants / test).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(ROOT / test, mutants / test)
    survived = 0
    for name in names:
        env = {**os.environ, "MUTANT_UNDER_TEST": name}
        rc = subprocess.call(["nice", "-n", "19", sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                              "-W", "ignore", test], cwd=mutants, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        print("killed  " if rc == 1 else f"survived (pytest exit {rc})", name, flush=True)
        survived += rc != 1
    return 1 if survived else 0


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] not in PROFILES:
        sys.exit(f"usage: {sys.argv[0]} {{{','.join(PROFILES)}}} run|results|show|score [ARGS]")
    profile, cmd, rest = sys.argv[1], sys.argv[2], sys.argv[3:]
    if cmd == "check":
        sys.exit(check(profile, rest[0], rest[1:]))
    work = refresh(profile)
    if cmd == "score":
        args = [sys.executable, str(ROOT / "tests" / "mutation_score.py"), "--mutants", str(work / "mutants"),
                "--equivalent", str(ROOT / "docs" / "testing.md")]
    else:
        mutmut = str(Path(sys.executable).with_name("mutmut"))
        extra = ["--max-children", "1"] if cmd == "run" else []
        args = ["nice", "-n", "19", mutmut, cmd, *extra, *rest]
    sys.exit(subprocess.call(args, cwd=work, env=os.environ))


if __name__ == "__main__":
    main()
