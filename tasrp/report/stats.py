"""Statistics behind the tables (section 5.2, SPEC §6).

Two levels of uncertainty are kept apart:

- within one trained policy, over its evaluation rounds: mean, sample std (ddof = 1)
  and the 95 % t-interval `mean ± t(0.975, n - 1) * s / sqrt(n)`, which is how the
  paper's Table 7 is computed from its Table 6 (n = 10 rounds, t = 2.262);
- across training seeds: the interquartile mean (IQM) and its stratified bootstrap
  confidence interval, following rliable (Agarwal et al., 2021).

All functions are pure; array shapes are given in the docstrings.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats as scipy_stats

SUMMARY_COLUMNS = ("n", "mean", "std", "ci_low", "ci_high", "total")


def sample_mean_std(values: ArrayLike) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof = 1) of `values` `[n]`.

    The std is NaN for n = 1 (undefined), never 0; n = 0 raises.
    """
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("mean and std of an empty sample")
    std = float(np.std(x, ddof=1)) if x.size > 1 else float("nan")
    return float(np.mean(x)), std


def t_critical(n: int, confidence: float = 0.95) -> float:
    """Two-sided Student-t quantile t((1 + confidence) / 2, n - 1); t_critical(10) = 2.262."""
    if n < 2:
        raise ValueError(f"a t-interval needs n >= 2 samples, got {n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return float(scipy_stats.t.ppf(0.5 + confidence / 2.0, n - 1))


def t_interval(mean: float, std: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Confidence interval `mean ± t * std / sqrt(n)` of a mean over n samples (Table 7)."""
    half_width = t_critical(n, confidence) * std / math.sqrt(n)
    return mean - half_width, mean + half_width


def summarize_rounds(
    evaluations: pd.DataFrame,
    by: Sequence[str],
    metrics: Sequence[str],
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Per group and metric: n, mean, sample std, t-interval and total over the rows.

    `evaluations` has one row per evaluation round (columns `by` and `metrics`).
    Returns a long frame `[*by, metric, n, mean, std, ci_low, ci_high, total]`, one row per
    (group, metric); std and the interval are NaN where n < 2. `total` (the sum over the
    rounds) is what count metrics such as inter-UAV collisions are reported as.
    """
    missing = [c for c in (*by, *metrics) if c not in evaluations.columns]
    if missing:
        raise ValueError(f"evaluation frame lacks columns {missing}")
    rows = []
    for key, group in evaluations.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        for metric in metrics:
            values = group[metric].dropna().to_numpy(dtype=float)
            if values.size == 0:
                continue
            mean, std = sample_mean_std(values)
            low, high = (
                t_interval(mean, std, values.size, confidence)
                if values.size > 1
                else (float("nan"), float("nan"))
            )
            rows.append(
                {
                    **dict(zip(by, key, strict=True)),
                    "metric": metric,
                    "n": int(values.size),
                    "mean": mean,
                    "std": std,
                    "ci_low": low,
                    "ci_high": high,
                    "total": float(values.sum()),
                }
            )
    return pd.DataFrame(rows, columns=[*by, "metric", *SUMMARY_COLUMNS])


def scenario_average(
    per_scenario: pd.DataFrame,
    by: Sequence[str],
    count_metrics: Sequence[str],
    value: str = "value",
) -> pd.DataFrame:
    """Collapse the scenario axis as in Table 9: rates averaged, counts summed.

    `per_scenario` is long: `[*by, scenario, metric, value]`, one row per scenario.
    Returns `[*by, metric, value, n_scenarios, scenarios]`; metrics in `count_metrics` are
    summed, every other metric is averaged. `n_scenarios` lets the caller refuse a
    partial average (a scenario without data is not silently dropped from the report).
    """
    rows = []
    for key, group in per_scenario.groupby([*by, "metric"], sort=True):
        *group_key, metric = key
        reduce = np.sum if metric in count_metrics else np.mean
        rows.append(
            {
                **dict(zip(by, group_key, strict=True)),
                "metric": metric,
                value: float(reduce(group[value].to_numpy(dtype=float))),
                "n_scenarios": int(group["scenario"].nunique()),
                "scenarios": tuple(sorted(group["scenario"].unique())),
            }
        )
    return pd.DataFrame(rows, columns=[*by, "metric", value, "n_scenarios", "scenarios"])


def scenario_range(
    per_scenario: pd.DataFrame, by: Sequence[str], value: str = "value"
) -> pd.DataFrame:
    """Min-max over scenarios as in Table 2.

    `[*by, scenario, metric, value]` -> `[*by, metric, low, high, n_scenarios]`.
    """
    grouped = per_scenario.groupby([*by, "metric"], sort=True)
    out = grouped[value].agg(low="min", high="max").reset_index()
    out["n_scenarios"] = grouped["scenario"].nunique().to_numpy()
    return out


def iqm(scores: ArrayLike) -> float:
    """Interquartile mean of all scores (any shape, e.g. `[runs, tasks]`), flattened.

    rliable's definition, `scipy.stats.trim_mean(x, 0.25)`: sort the n values, drop
    floor(n / 4) from each end, average the rest. For n not a multiple of 4 this keeps
    slightly more than half (n = 10 keeps the middle 6); no fractional weights are used.
    """
    x = np.asarray(scores, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("IQM of an empty sample")
    return float(scipy_stats.trim_mean(x, proportiontocut=0.25))


def batched_iqm(replicates: np.ndarray) -> np.ndarray:
    """IQM of each replicate: `[reps, runs, tasks]` -> `[reps]` (same definition as `iqm`)."""
    flat = np.asarray(replicates, dtype=float).reshape(len(replicates), -1)
    return scipy_stats.trim_mean(flat, proportiontocut=0.25, axis=1)


def stratified_bootstrap_ci(
    scores: ArrayLike,
    statistic: Callable[[np.ndarray], np.ndarray] = batched_iqm,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of an aggregate score by stratified bootstrap.

    `scores` is `[runs, tasks]` (here: training seeds x validation scenarios; a 1-D
    `[runs]` is one task). Each replicate resamples the runs with replacement
    independently within every task column (rliable's stratified bootstrap). `statistic`
    maps the stack of replicates `[reps, runs, tasks]` to `[reps]` (vectorised, so that
    thousands of replicates cost milliseconds; the default is the IQM). Returns the
    (1 - confidence) / 2 and (1 + confidence) / 2 percentiles of the replicate
    statistics. Deterministic for a fixed `seed`.
    """
    matrix = np.asarray(scores, dtype=float)
    if matrix.ndim == 1:
        matrix = matrix[:, None]
    if matrix.ndim != 2 or matrix.size == 0:
        raise ValueError(f"scores must be a non-empty [runs, tasks] array, got {matrix.shape}")
    if np.isnan(matrix).any():
        raise ValueError("scores contain NaN: every run needs a score on every task")
    if reps < 1:
        raise ValueError(f"reps must be positive, got {reps}")
    runs, tasks = matrix.shape
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, runs, size=(reps, runs, tasks))
    replicates = matrix[picks, np.arange(tasks)]  # [reps, runs, tasks]
    values = np.asarray(statistic(replicates), dtype=float)
    if values.shape != (reps,):
        raise ValueError(f"statistic must return one value per replicate, got {values.shape}")
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(values, [tail, 100.0 - tail])
    return float(low), float(high)


def seed_score_matrix(
    evaluations: pd.DataFrame,
    metric: str,
    scenarios: Sequence[str],
    run_column: str = "run_id",
) -> tuple[np.ndarray, list]:
    """Per-run score matrix for the cross-seed statistics.

    `evaluations` holds the rounds of one algorithm/noise cell (columns `run_column`,
    `scenario`, `metric`). Each run's score on a scenario is its mean over rounds.
    Returns (`[runs, len(scenarios)]` matrix, run ids in row order); only runs evaluated
    on every requested scenario are kept, so the strata stay balanced.
    """
    per_run = (
        evaluations[evaluations["scenario"].isin(scenarios)]
        .groupby([run_column, "scenario"])[metric]
        .mean()
        .unstack("scenario")
    )
    per_run = per_run.reindex(columns=list(scenarios)).dropna(axis=0, how="any").sort_index()
    return per_run.to_numpy(dtype=float), list(per_run.index)
