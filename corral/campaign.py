"""A campaign: many scenarios, each run in-process in a worker, one row per scenario.

The pieces the command line (:mod:`corral.campaign_cli`) puts together:

* :func:`run_one` -- the worker: load one file, apply the campaign's overrides, ask
  the pre-run check whether the scenario is possible, run it, write its
  ``summary.json`` and ``timeseries.npz``, return its :func:`row_of`;
* :func:`run_all` -- a process pool over the files with per-tick progress; a worker
  that raises becomes an error row, a worker process that dies is retried alone
  once and then becomes an error row, so one bad scenario never ends the campaign;
* :func:`campaign_record` -- the ``campaign.json`` dictionary.
"""

from __future__ import annotations

import json
import multiprocessing
import queue as queue_mod
import time
import traceback
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing.managers import SyncManager
from pathlib import Path
from typing import Callable

import numpy as np

from agent.safety.checks import check_scenario
from wire.overrides import with_overrides as shared_overrides
from wire.scenario import Scenario, load_scenario

from .campaign_orphans import die_with_parent
from .campaign_why import violation_details

__all__ = ["Job", "run_one", "run_all", "row_of", "campaign_record", "pre_run_check", "with_overrides", "ROW_KEYS"]

#: the keys of a row of campaign.json (the contract of issue 12, then what helps reading it)
ROW_KEYS = ("file", "seed", "min_s", "violations", "containment_error", "infeasible", "slack", "impossible", "verdict", "reason",
            "model", "followers", "containment_error_max", "fallbacks", "violating_pairs", "wall_s", "error", "first_violations",
            "containment_bound", "containment_excess")


@dataclass(frozen=True)
class Job:
    """One scenario of a campaign: the file, the overrides and where its run directory goes."""

    index: int
    file: str
    run_dir: str
    duration_s: float | None = None
    filter: str | None = None


def with_overrides(sc: Scenario, *, duration_s: float | None = None, filter: str | None = None) -> Scenario:
    """``sc`` with run.duration_s and safety.filter replaced (:func:`wire.overrides.with_overrides`)."""
    return shared_overrides(sc, duration_s=duration_s, filter=filter)


def certificate_verdict(sc: Scenario) -> tuple[str | None, str]:
    """The reference filter's verdict on ``sc`` (valid / impossible / unknown) and its reason
    (:func:`agent.safety.certificate.certify_scenario`); (None, why) when the check itself fails."""
    from agent.safety.certificate import certify_scenario

    try:
        cert = certify_scenario(sc)
    except Exception as exc:  # noqa: BLE001 - no verdict is reported as such, the run goes ahead
        return None, f"certificate failed: {type(exc).__name__}: {exc}"
    return cert.verdict, cert.reason


def pre_run_check(sc: Scenario) -> tuple[bool | None, str]:
    """(impossible, reason) from ``agent.safety.checks.check_scenario``; (None, why) when there is no verdict.

    The reason names the check's own reason, else the first passages the inflated safe
    sets close (a closed passage alone does not make a scenario impossible).  A check
    that raises gives no verdict; the scenario still runs.
    """
    try:
        check = check_scenario(sc)
    except Exception as exc:  # noqa: BLE001 - no verdict is reported as such, the run goes ahead
        return None, f"pre-run check failed: {type(exc).__name__}: {exc}"
    reason = check.reason
    if not reason and check.passages:
        shown = [f"{p.where}{'' if p.t_s is None else f' at t = {p.t_s:.0f} s'}: gap {p.gap:.2f} < {p.needed:.2f}"
                 for p in check.passages[:3]]
        more = len(check.passages) - len(shown)
        reason = "closed passages: " + "; ".join(shown) + (f"; and {more} more" if more else "")
    return bool(check.impossible), reason


def row_of(file: str, sc: Scenario, summary: dict, impossible: bool | None, reason: str) -> dict:
    """One campaign row from a run's ``summary.json`` dictionary."""
    qp = summary["qp"]
    ce = summary["containment_error"]
    return {
        "file": file,
        "seed": sc.run.seed,
        "min_s": summary["min_s"]["overall"],
        "violations": summary["violations"],
        "containment_error": ce["mean"],
        "infeasible": qp["infeasible"],
        "slack": qp["modes"].get("slack", 0),
        "impossible": impossible,
        "verdict": None,
        "reason": reason,
        "model": sc.model.kind,
        "followers": len(sc.follower),
        "containment_error_max": ce["max"],
        "fallbacks": qp["fallbacks"],
        "violating_pairs": summary["violating_pairs"],
        "wall_s": summary["wall_s"],
        "error": None,
        "first_violations": [],
        # the lower bound of the containment error for any safe controller, and the excess over it
        "containment_bound": ce.get("bound_mean"),
        "containment_excess": ce.get("excess_mean"),
    }


def error_row(job: Job, message: str) -> dict:
    """The row of a scenario whose worker failed: every number None, the failure in ``error``."""
    row: dict = {key: None for key in ROW_KEYS}
    row.update({"file": job.file, "reason": "", "error": message})
    return row


def run_one(job: Job, progress: "queue_mod.Queue | None" = None) -> dict:
    """The worker: run one scenario, write its run directory, return its row (never raises)."""
    try:
        from .inproc import run_inproc
        from .output import write_run

        base = load_scenario(job.file)
        base = with_overrides(base, duration_s=job.duration_s)
        sc = with_overrides(base, filter=job.filter)
        verdict: str | None = None
        if sc.safety.filter == "reference":
            verdict, reason = certificate_verdict(sc)
            impossible = None if verdict is None else verdict == "impossible"
        else:
            impossible, reason = pre_run_check(base)

        def tick(k: int, n: int) -> None:
            if progress is not None:
                progress.put((job.index, k, n))

        result = run_inproc(sc, progress=tick)
        summary = dict(result.summary, impossible=impossible, impossible_reason=reason, verdict=verdict)
        write_run(Path(job.run_dir), summary, result.series, Path(job.file))
        row = row_of(job.file, sc, summary, impossible, reason)
        row["verdict"] = verdict
        if summary["violations"]:
            row["first_violations"] = violation_details(sc, result.series, summary["barriers"], sc.control.tau_max)
        return row
    except Exception as exc:  # noqa: BLE001 - a failing scenario is a row of the table, not the end of the campaign
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return error_row(job, f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})")


def _drain(q: "queue_mod.Queue", on_tick: Callable[[int, int, int], None] | None) -> None:
    while True:
        try:
            index, k, n = q.get_nowait()
        except (queue_mod.Empty, EOFError, OSError):
            return
        if on_tick is not None:
            on_tick(index, k, n)


def _pool_pass(jobs: list[Job], workers: int, worker: Callable, q: "queue_mod.Queue",
               on_tick: Callable[[int, int, int], None] | None, on_done: Callable[[Job, dict], None]) -> list[Job]:
    """Run ``jobs`` on one pool; return the jobs whose worker process died (the pool broke under them)."""
    broken: list[Job] = []
    # forkserver: workers do not inherit the progress bar's thread; both the server and the
    # workers die with their parent (corral.campaign_orphans), so a killed campaign stops
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["corral.campaign_orphans"])
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=die_with_parent)
    try:
        pending: dict[Future, Job] = {pool.submit(worker, job, q): job for job in jobs}
        while pending:
            _drain(q, on_tick)
            for fut in [f for f in pending if f.done()]:
                job = pending.pop(fut)
                try:
                    on_done(job, fut.result())
                except BrokenProcessPool:
                    broken.append(job)
                except Exception as exc:  # noqa: BLE001 - e.g. a result that does not pickle
                    on_done(job, error_row(job, f"{type(exc).__name__}: {exc}"))
            time.sleep(0.1)
        _drain(q, on_tick)
    except BaseException:  # Ctrl-C, SIGTERM: stop the simulations now, not after they finish
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return broken


def run_all(jobs: list[Job], workers: int, worker: Callable[[Job, "queue_mod.Queue | None"], dict] = run_one,
            on_tick: Callable[[int, int, int], None] | None = None,
            on_done: Callable[[Job, dict], None] | None = None) -> list[dict]:
    """Run every job on ``workers`` processes; the rows come back in the order of ``jobs``.

    ``on_tick(index, k, n)`` reports a worker's progress, ``on_done(job, row)`` a finished row.
    A job whose worker process died is retried alone on a one-process pool (so a crash
    is pinned on the scenario that caused it, not on its neighbours); if it dies again
    its row is an error row.
    """
    rows: dict[int, dict] = {}

    def done(job: Job, row: dict) -> None:
        rows[job.index] = row
        if on_done is not None:
            on_done(job, row)

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["corral.campaign_orphans"])
    manager = SyncManager(ctx=ctx)
    manager.start(die_with_parent)  # the progress queue's server dies with the campaign too
    try:
        q = manager.Queue()
        broken = _pool_pass(jobs, workers, worker, q, on_tick, done)
        for job in broken:
            for again in _pool_pass([job], 1, worker, q, on_tick, done):
                done(again, error_row(again, "worker process died (twice, alone the second time)"))
    finally:
        manager.shutdown()
    return [rows[job.index] for job in jobs]


def campaign_record(rows: list[dict], *, filter_name: str | None, duration_s: float | None, wall_s: float) -> dict:
    """The ``campaign.json`` dictionary.

    ``violation_rate`` is the fraction of the scenarios that ran (no error) with at least
    one violating follower-barrier pair; ``violation_rate_possible`` the same over the
    scenarios the pre-run check did not call impossible.
    """
    ran = [r for r in rows if r["error"] is None]
    possible = [r for r in ran if not r["impossible"]]
    valid = [r for r in ran if r.get("verdict") == "valid"]

    def rate(rs: list[dict]) -> float | None:
        return sum(1 for r in rs if r["violations"] > 0) / len(rs) if rs else None

    excess = sorted(r["containment_excess"] for r in ran if r.get("containment_excess") is not None)
    return {
        "scenarios": rows,
        "violation_rate": rate(ran),
        # the median over the scenarios of the mean excess of the containment error over its lower bound
        "excess_median": float(np.median(excess)) if excess else None,
        "violation_rate_possible": rate(possible),
        "violated": [r["file"] for r in ran if r["violations"] > 0],
        "impossible": [r["file"] for r in ran if r["impossible"]],
        "valid_fraction": len(valid) / len(ran) if ran and any(r.get("verdict") for r in ran) else None,
        "violated_valid": [r["file"] for r in valid if r["violations"] > 0],
        "unknown": [r["file"] for r in ran if r.get("verdict") == "unknown"],
        "errors": [r["file"] for r in rows if r["error"] is not None],
        "filter": filter_name,
        "duration_s": duration_s,
        "wall_s": wall_s,
    }


def write_record(out: Path, record: dict) -> Path:
    path = out / "campaign.json"
    tmp = path.with_name("campaign.json.tmp")
    tmp.write_text(json.dumps(record, indent=2))
    tmp.replace(path)
    return path
