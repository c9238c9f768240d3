"""The report's table types: a table with its provenance and the cells it could not fill.

Every table enumerates the paper's full grid of cells; a cell without data is never filled
in: its `ours` says MISSING and the table's `missing` lists which algorithm / scenario /
noise is absent and which grid file would produce it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import pandas as pd

from tasrp.report import paper_values as pv

EVALUATION_COLUMNS = ("run_id", "algorithm", "noise", "scenario", "round", *pv.METRICS)
RUN_COLUMNS = (
    "run_id",
    "algorithm",
    "scenario",
    "noise",
    "seed",
    "git_commit",
    "device_name",
    "wall_time_s",
    "throughput",
)
GRID_FILES = {
    "calibration": "experiments/calibration/defaults.yaml",
    "main": "experiments/paper-main.yaml",
    "noise": "experiments/paper-noise.yaml",
    "ablation": "experiments/paper-ablation.yaml",
}
MISSING = "MISSING"


def grid_for(algorithm: str, noise: str) -> str:
    """The grid spec whose runs fill a cell: noisy -> paper-noise, ablation variants ->
    paper-ablation, everything else (the five main methods, clean) -> paper-main."""
    if noise == "noisy":
        return GRID_FILES["noise"]
    if algorithm.startswith("tasrp-"):
        return GRID_FILES["ablation"]
    return GRID_FILES["main"]


@dataclass(frozen=True)
class MissingCell:
    """A table cell with no data: what is absent and which grid file would produce it."""

    algorithm: str
    noise: str
    scenario: str | None  # None: the cell spans all scenarios (or none, as in Table 8)
    metric: str | None
    reason: str
    grid: str

    def describe(self) -> str:
        where = [f"algorithm={self.algorithm}", f"noise={self.noise}"]
        if self.scenario is not None:
            where.append(f"scenario={self.scenario}")
        if self.metric is not None:
            where.append(f"metric={self.metric}")
        return f"{MISSING}: {' '.join(where)} ({self.reason}); fill with {self.grid}"


ATTEMPT_LIST_SEPARATOR = "; "


def listed_values(runs: pd.DataFrame, listed: str, single: str) -> tuple[str, ...]:
    """The distinct values of `runs[listed]` (every attempt's, `ATTEMPT_LIST_SEPARATOR`-
    joined: the `devices` and `commits` columns read from the database) or, in a frame
    without that column, of `runs[single]` (the latest attempt's), sorted."""
    if listed in runs.columns:
        values = {
            value
            for cell in runs[listed].dropna()
            for value in str(cell).split(ATTEMPT_LIST_SEPARATOR)
            if value
        }
    else:
        values = {str(value) for value in runs[single].dropna().unique()}
    return tuple(sorted(values))


@dataclass(frozen=True)
class Provenance:
    """The runs behind a table, the commits they were built from and the devices used."""

    run_ids: tuple[str, ...]
    commits: tuple[str, ...]
    devices: tuple[str, ...]

    @classmethod
    def from_runs(cls, runs: pd.DataFrame, run_ids: Sequence) -> Provenance:
        used = runs[runs["run_id"].isin(list(run_ids))]
        return cls(
            run_ids=tuple(sorted(str(r) for r in used["run_id"].unique())),
            commits=listed_values(used, "commits", "git_commit"),
            devices=listed_values(used, "devices", "device_name"),
        )

    def to_dict(self) -> dict[str, list[str]]:
        return {
            "run_ids": list(self.run_ids),
            "commits": list(self.commits),
            "devices": list(self.devices),
        }


@dataclass(frozen=True)
class ReportTable:
    """A rendered table: the full frame (display strings and numbers), the columns shown
    in Markdown / LaTeX, its caption, provenance and missing cells."""

    name: str
    caption: str
    frame: pd.DataFrame
    display_columns: tuple[str, ...]
    provenance: Provenance
    missing: tuple[MissingCell, ...] = field(default=())

    @property
    def display(self) -> pd.DataFrame:
        return self.frame.loc[:, list(self.display_columns)]
