"""Cell statistics of the report's tables (SPEC §6) and how a cell is written.

A rate cell is the mean ± sample std over all evaluation rounds of the matching runs (with
one training seed: the paper's 10 rounds); its 95 % t-interval uses the same rounds. A
collision cell is the count summed over the rounds of a run, averaged over runs. Across
training seeds each cell also carries the IQM of the per-run scores and its stratified
bootstrap CI (NaN with a single seed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from tasrp.report import paper_values as pv
from tasrp.report import stats
from tasrp.report.table_types import EVALUATION_COLUMNS, MISSING, RUN_COLUMNS, MissingCell, grid_for

# --------------------------------------------------------------------------- inputs


def require_columns(frame: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    absent = [c for c in columns if c not in frame.columns]
    if absent:
        raise ValueError(f"{what} frame lacks columns {absent}; expected at least {list(columns)}")


def select_evaluations(
    evaluations: pd.DataFrame, runs: pd.DataFrame, training_scenario: str | None = None
) -> pd.DataFrame:
    """Check both frames and keep the evaluation rows of runs trained on `training_scenario`.

    With `training_scenario=None` every run is used, but runs of one algorithm and noise
    trained on different layout distributions are refused rather than pooled.
    """
    require_columns(evaluations, EVALUATION_COLUMNS, "evaluation")
    require_columns(runs, RUN_COLUMNS, "runs")
    unknown_scenarios = set(evaluations["scenario"]) - set(pv.SCENARIO_ORDER)
    if unknown_scenarios:
        raise ValueError(
            f"evaluation scenarios {sorted(unknown_scenarios)} are not validation scenarios "
            f"{list(pv.SCENARIO_ORDER)}"
        )
    orphans = set(evaluations["run_id"]) - set(runs["run_id"])
    if orphans:
        raise ValueError(f"evaluations of runs absent from the runs frame: {sorted(orphans)}")
    if training_scenario is not None:
        keep = runs.loc[runs["scenario"] == training_scenario, "run_id"]
        return evaluations[evaluations["run_id"].isin(keep)]
    used = evaluations[["run_id", "algorithm", "noise"]].drop_duplicates()
    trained = used.merge(runs[["run_id", "scenario"]], on="run_id")
    distributions = trained.groupby(["algorithm", "noise"])["scenario"].unique()
    mixed = {k: sorted(v) for k, v in distributions.items() if len(v) > 1}
    if mixed:
        raise ValueError(
            f"runs trained on different layout distributions would be pooled: {mixed}; "
            "pass training_scenario to choose one"
        )
    return evaluations


# --------------------------------------------------------------------------- cells


def scenario_cells(
    evaluations: pd.DataFrame,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> pd.DataFrame:
    """Per (algorithm, noise, scenario, metric) statistics of our evaluation rounds.

    `evaluations`: `[rows, EVALUATION_COLUMNS]`, one row per round. Returns
    `[algorithm, noise, scenario, metric, n_runs, n_rounds, value, mean, std, ci_low,
    ci_high, iqm, iqm_low, iqm_high]`, where `value` is what the table shows (rates: mean
    over pooled rounds; counts: per-run total over rounds, averaged over runs).
    `bootstrap_reps=0` skips the cross-seed bootstrap (iqm_low / iqm_high NaN).
    """
    by = ["algorithm", "noise", "scenario"]
    pooled = stats.summarize_rounds(evaluations, by, pv.METRICS)
    rows = []
    for cell in pooled.itertuples(index=False):
        group = evaluations[
            (evaluations["algorithm"] == cell.algorithm)
            & (evaluations["noise"] == cell.noise)
            & (evaluations["scenario"] == cell.scenario)
        ]
        per_run = group.groupby("run_id")[cell.metric]
        is_count = cell.metric in pv.COUNT_METRICS
        scores = (per_run.sum(min_count=1) if is_count else per_run.mean()).dropna()
        iqm_low, iqm_high = (
            stats.stratified_bootstrap_ci(
                scores.to_numpy(), reps=bootstrap_reps, seed=bootstrap_seed
            )
            if len(scores) > 1 and bootstrap_reps > 0
            else (math.nan, math.nan)
        )
        rows.append(
            {
                "algorithm": cell.algorithm,
                "noise": cell.noise,
                "scenario": cell.scenario,
                "metric": cell.metric,
                "n_runs": len(scores),
                "n_rounds": cell.n,
                "value": float(scores.mean()) if is_count else cell.mean,
                "mean": cell.mean,
                "std": cell.std,
                "ci_low": cell.ci_low,
                "ci_high": cell.ci_high,
                "iqm": stats.iqm(scores.to_numpy()),
                "iqm_low": iqm_low,
                "iqm_high": iqm_high,
            }
        )
    columns = [
        *by, "metric", "n_runs", "n_rounds", "value", "mean", "std",
        "ci_low", "ci_high", "iqm", "iqm_low", "iqm_high",
    ]
    return pd.DataFrame(rows, columns=columns)


def lookup(frame: pd.DataFrame, **key: object) -> pd.Series | None:
    mask = np.ones(len(frame), dtype=bool)
    for column, value in key.items():
        mask &= (frame[column] == value).to_numpy()
    hits = frame[mask]
    if len(hits) > 1:
        raise ValueError(f"more than one row for {key}")
    return None if hits.empty else hits.iloc[0]


# --------------------------------------------------------------------------- formatting


def fmt(value: float, digits: int) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def fmt_count(value: float) -> str:
    if not np.isfinite(value):
        return "n/a"
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


def fmt_metric(metric: str, value: float, digits: int = 3) -> str:
    return fmt_count(value) if metric in pv.COUNT_METRICS else fmt(value, digits)


def fmt_mean_std(mean: float, std: float, digits: int) -> str:
    return f"{fmt(mean, digits)} ± {fmt(std, digits)}"


def fmt_interval(low: float, high: float, digits: int = 3) -> str:
    return f"[{fmt(low, digits)}, {fmt(high, digits)}]"


def fmt_iqm(cell: pd.Series, metric: str) -> str:
    if cell["n_runs"] < 2:
        return "n/a (1 seed)"
    low, high = (fmt_metric(metric, cell[k]) for k in ("iqm_low", "iqm_high"))
    return f"{fmt_metric(metric, cell['iqm'])} [{low}, {high}]"


def ours_cell(cell: pd.Series | None, metric: str) -> str:
    if cell is None:
        return MISSING
    if metric in pv.COUNT_METRICS:
        return fmt_count(cell["value"])
    return fmt_mean_std(cell["mean"], cell["std"], 3)


def missing_cell(
    algorithm: str, noise: str, scenario: str | None, metric: str | None, reason: str
) -> MissingCell:
    return MissingCell(algorithm, noise, scenario, metric, reason, grid_for(algorithm, noise))


def unique(cells: Sequence[MissingCell]) -> tuple[MissingCell, ...]:
    return tuple(dict.fromkeys(cells))


def absence_reason(cells: pd.DataFrame, algorithm: str, noise: str, scenario: str) -> str:
    has_run = ((cells["algorithm"] == algorithm) & (cells["noise"] == noise)).any()
    if not has_run:
        return "no evaluated runs"
    has_scenario = (
        (cells["algorithm"] == algorithm)
        & (cells["noise"] == noise)
        & (cells["scenario"] == scenario)
    ).any()
    return "metric not recorded" if has_scenario else "no evaluation on this scenario"
