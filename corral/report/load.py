"""Load a run directory (summary.json, timeseries.npz, scenario.toml) for reports."""

from __future__ import annotations

import json
import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from wire.scenario import Scenario, ScenarioError, load_scenario, upgrade_layout

__all__ = ["RunData", "load_run", "RunDirError", "label_of"]

log = logging.getLogger("corral.report")

#: how the paper names the filter variants
FILTER_LABELS = {"reference": "reference", "ob-cbf": "OB-CBF", "n-cbf": "N-CBF", "r-cbf": "R-CBF", "gp-cbf": "GP-CBF", "apf": "APF",
                 "none": "no filter"}


class RunDirError(ValueError):
    """A directory that is not a usable run directory (message names the missing file)."""


@dataclass
class RunData:
    """One run directory.

    Attributes
    ----------
    path : Path
    summary : dict
        ``summary.json``.
    series : dict of ndarray
        ``timeseries.npz`` (t (T,), q (T, m, d), s (T, m, nb), err (T, m), ...); empty when absent.
    scenario : Scenario or None
        ``scenario.toml`` of the run, when present and valid.
    """

    path: Path
    summary: dict
    series: dict[str, np.ndarray] = field(default_factory=dict)
    scenario: Scenario | None = None

    @property
    def filter(self) -> str:
        return str(self.summary.get("filter", "?"))

    @property
    def barrier(self) -> str:
        return str(self.summary.get("barrier", "?"))

    @property
    def barriers(self) -> list[str]:
        names = self.summary.get("barriers")
        if names:
            return list(names)
        nb = self.series["s"].shape[-1] if "s" in self.series else 0
        return [f"s{k + 1}" for k in range(nb)]

    @property
    def follower_ids(self) -> list[int]:
        if self.scenario is not None:
            return list(self.scenario.follower_ids)
        per = self.summary.get("min_s", {}).get("per_follower", {})
        ids = sorted(int(k) for k in per) if per else []
        m = self.series["q"].shape[1] if "q" in self.series else len(ids)
        return ids if len(ids) == m else list(range(1, m + 1))

    @property
    def label(self) -> str:
        return label_of(self)


def label_of(run: RunData) -> str:
    """``OB-CBF (ecbf)``-style label of a run."""
    return f"{FILTER_LABELS.get(run.filter, run.filter)} ({run.barrier})"


def load_run(path: Path | str, need_series: bool = True) -> RunData:
    """Read a run directory.

    Parameters
    ----------
    path : Path or str
    need_series : bool
        Raise when ``timeseries.npz`` is missing.

    Returns
    -------
    RunData

    Raises
    ------
    RunDirError
        No ``summary.json`` (or no ``timeseries.npz`` when needed).
    """
    path = Path(path)
    sj = path / "summary.json"
    if not sj.is_file():
        raise RunDirError(f"{path}: no summary.json (not a run directory; run `corral run ... --out {path}`)")
    summary = json.loads(sj.read_text())
    series: dict[str, np.ndarray] = {}
    npz = path / "timeseries.npz"
    if npz.is_file():
        with np.load(npz) as data:
            series = {k: data[k] for k in data.files}
    elif need_series:
        raise RunDirError(f"{path}: no timeseries.npz")
    scenario = _scenario_of(path / "scenario.toml") if (path / "scenario.toml").is_file() else None
    return RunData(path, summary, series, scenario)


def _scenario_of(toml: Path) -> Scenario | None:
    """The run's scenario; a copy that today's checks reject (an older run) is still read for its geometry."""
    try:
        return load_scenario(toml)
    except ScenarioError as exc:
        try:
            raw = tomllib.loads(toml.read_text())
            upgrade_layout(raw, str(toml), drop_removed=True)
            sc = msgspec.convert(raw, Scenario, strict=False)
            log.info("%s fails today's checks (%s); using it for the figures anyway", toml, exc)
            return sc
        except (msgspec.ValidationError, tomllib.TOMLDecodeError) as exc2:
            log.warning("%s unusable (%s); figures without obstacle radii / constraints", toml, exc2)
            return None
