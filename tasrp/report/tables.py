"""Tables 2, 6, 7, 8, 9 and 10 rebuilt from evaluation and run frames, beside the paper's.

Inputs (long formats; see docs/reports.md):

- evaluations: one row per (run, validation scenario, round) with columns
  `run_id, algorithm, noise, seed, scenario, round` and the metric columns
  `success_rate, obstacle_crash_rate, boundary_crash_rate, inter_uav_collisions`;
- runs: one row per run with `run_id, algorithm, scenario` (the *training* layout
  distribution), `noise, seed, git_commit, device_name, wall_time_s, throughput`; where
  present, `commits` and `devices` (every attempt's, `; `-joined) name the provenance
  instead of the latest attempt's `git_commit` and `device_name`.

Every table enumerates the paper's full grid of cells (`tasrp.report.table_types`); a cell
without data is never filled in. The cell statistics are `tasrp.report.cells`'; the
writers (Markdown, LaTeX, CSV, JSON) are `tasrp.report.table_writers`'.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from tasrp.report import paper_values as pv
from tasrp.report import stats
from tasrp.report.cells import (
    absence_reason,
    fmt,
    fmt_count,
    fmt_interval,
    fmt_iqm,
    fmt_mean_std,
    fmt_metric,
    lookup,
    missing_cell,
    ours_cell,
    require_columns,
    scenario_cells,
    select_evaluations,
    unique,
)
from tasrp.report.table_types import (
    MISSING,
    RUN_COLUMNS,
    MissingCell,
    Provenance,
    ReportTable,
    listed_values,
)

# --------------------------------------------------------------------------- per-scenario tables


def _per_scenario_rows(
    cells: pd.DataFrame,
    algorithms: Sequence[str],
    metrics: Sequence[str],
    paper: pd.DataFrame,
    paper_text: Callable[[pd.Series, str], str],
    ours_text: Callable[[pd.Series | None, str], str],
) -> tuple[list[dict], list[MissingCell]]:
    rows, missing = [], []
    for scenario in pv.SCENARIO_ORDER:
        for metric in metrics:
            for algorithm in algorithms:
                cell = lookup(
                    cells, algorithm=algorithm, noise="clean", scenario=scenario, metric=metric
                )
                reference = lookup(paper, algorithm=algorithm, scenario=scenario, metric=metric)
                gap = None
                if cell is None:
                    reason = absence_reason(cells, algorithm, "clean", scenario)
                    # Only an unrecorded metric is metric-specific; absent runs span all.
                    gap_metric = metric if reason == "metric not recorded" else None
                    gap = missing_cell(algorithm, "clean", scenario, gap_metric, reason)
                    missing.append(gap)
                rows.append(
                    {
                        "scenario": scenario,
                        "metric": metric,
                        "algorithm": algorithm,
                        "ours": ours_text(cell, metric),
                        "paper": paper_text(reference, metric),
                        "n_runs": 0 if cell is None else int(cell["n_runs"]),
                        "n_rounds": 0 if cell is None else int(cell["n_rounds"]),
                        "missing": "" if gap is None else gap.describe(),
                        "_cell": cell,
                        "_paper": reference,
                    }
                )
    return rows, missing


def _table6_paper_text(reference: pd.Series, metric: str) -> str:
    if metric in pv.COUNT_METRICS:
        return fmt_count(reference["mean"])
    return fmt_mean_std(reference["mean"], reference["std"], 2)


def _numeric(rows: list[dict], fields: dict[str, tuple[str, str]]) -> pd.DataFrame:
    """Turn `_cell` / `_paper` series in `rows` into numeric columns; `fields` maps an
    output column to (source, field)."""
    out = []
    for row in rows:
        record = {k: v for k, v in row.items() if not k.startswith("_")}
        for column, (source, name) in fields.items():
            series = row[source]
            record[column] = math.nan if series is None else float(series[name])
        out.append(record)
    return pd.DataFrame(out)


# The numeric columns every per-scenario table writes from its cells, in this order.
_OURS_FIELDS = {
    "ours_value": ("_cell", "value"),
    "ours_mean": ("_cell", "mean"),
    "ours_std": ("_cell", "std"),
    "ours_iqm": ("_cell", "iqm"),
    "ours_iqm_low": ("_cell", "iqm_low"),
    "ours_iqm_high": ("_cell", "iqm_high"),
}


def _clean_per_scenario_table(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    algorithms: Sequence[str],
    paper: pd.DataFrame,
    paper_text: Callable[[pd.Series, str], str],
    fields: dict[str, tuple[str, str]],
    *,
    name: str,
    caption: str,
    training_scenario: str | None,
    bootstrap_reps: int,
    bootstrap_seed: int,
) -> ReportTable:
    """A table of `algorithms`' clean runs per scenario and metric beside `paper`: each row's
    cell as `ours`, the IQM across seeds, and the numeric columns `fields` (Tables 6, 10)."""
    evaluations = select_evaluations(evaluations, runs, training_scenario)
    chosen = evaluations[
        evaluations["algorithm"].isin(algorithms) & (evaluations["noise"] == "clean")
    ]
    cells = scenario_cells(chosen, bootstrap_reps, bootstrap_seed)
    rows, missing = _per_scenario_rows(
        cells, algorithms, pv.METRICS, paper, paper_text, ours_cell
    )
    for row in rows:
        row["iqm_seeds"] = "" if row["_cell"] is None else fmt_iqm(row["_cell"], row["metric"])
    return ReportTable(
        name=name,
        caption=caption,
        frame=_numeric(rows, fields),
        display_columns=(
            "scenario", "metric", "algorithm", "ours", "paper", "n_runs", "n_rounds",
            "iqm_seeds", "missing",
        ),
        provenance=Provenance.from_runs(runs, chosen["run_id"].unique()),
        missing=unique(missing),
    )


def build_table6(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    training_scenario: str | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> ReportTable:
    """Table 6: per scenario and metric, each main method's mean ± std (clean)."""
    return _clean_per_scenario_table(
        evaluations, runs, pv.MAIN_ALGORITHMS, pv.table6(), _table6_paper_text,
        {
            **_OURS_FIELDS,
            "paper_mean": ("_paper", "mean"),
            "paper_std": ("_paper", "std"),
        },
        name="table6",
        caption=(
            "Table 6. Main comparison over the three validation scenarios (clean observations): "
            "rates as mean ± sample std over evaluation rounds; inter-UAV collisions summed "
            "over the rounds of a run (averaged over runs). iqm_seeds: IQM across training "
            "seeds [95 % stratified bootstrap CI]."
        ),
        training_scenario=training_scenario,
        bootstrap_reps=bootstrap_reps,
        bootstrap_seed=bootstrap_seed,
    )


def policy_intervals(
    evaluations: pd.DataFrame, runs: pd.DataFrame, metrics: Sequence[str]
) -> pd.DataFrame:
    """Per policy (run) and scenario: the t-interval of each metric over its own rounds.

    `evaluations` `[rows, EVALUATION_COLUMNS]` (one row per round), `runs` gives each run's
    seed. Returns `[algorithm, noise, scenario, run_id, seed, metric, n, mean, std, ci_low,
    ci_high, total]`: `mean ± t(0.975, n - 1) s / sqrt(n)` with n the run's rounds (the
    paper's Table 7 footnote: n = 10, t = 2.262), never pooled across seeds.
    """
    seeded = evaluations.drop(columns=["seed"], errors="ignore").merge(
        runs[["run_id", "seed"]], on="run_id"
    )
    by = ["algorithm", "noise", "scenario", "run_id", "seed"]
    return stats.summarize_rounds(seeded, by, metrics)


_TABLE7_NUMBERS = (
    "ours_mean", "ours_low", "ours_high", "ours_iqm", "ours_iqm_low", "ours_iqm_high",
)


def build_table7(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    training_scenario: str | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> ReportTable:
    """Table 7: per policy (algorithm x seed) and scenario, the 95 % t-interval of its
    success and obstacle-crash rates over its own rounds (clean), beside the IQM across
    seeds with its stratified bootstrap CI. One row per policy; an algorithm without runs
    keeps one MISSING row per (scenario, metric)."""
    evaluations = select_evaluations(evaluations, runs, training_scenario)
    main = evaluations[
        evaluations["algorithm"].isin(pv.MAIN_ALGORITHMS) & (evaluations["noise"] == "clean")
    ]
    metrics = ("success_rate", "obstacle_crash_rate")
    cells = scenario_cells(main, bootstrap_reps, bootstrap_seed)
    policies = policy_intervals(main, runs, metrics)
    paper = pv.table7()
    rows, missing = [], []
    for scenario in pv.SCENARIO_ORDER:
        for metric in metrics:
            for algorithm in pv.MAIN_ALGORITHMS:
                reference = lookup(paper, algorithm=algorithm, scenario=scenario, metric=metric)
                cell = lookup(
                    cells, algorithm=algorithm, noise="clean", scenario=scenario, metric=metric
                )
                common = {
                    "scenario": scenario,
                    "metric": metric,
                    "algorithm": algorithm,
                    "paper": fmt_interval(reference["low"], reference["high"]),
                    "paper_low": float(reference["low"]),
                    "paper_high": float(reference["high"]),
                }
                if cell is None:
                    reason = absence_reason(cells, algorithm, "clean", scenario)
                    gap_metric = metric if reason == "metric not recorded" else None
                    gap = missing_cell(algorithm, "clean", scenario, gap_metric, reason)
                    missing.append(gap)
                    rows.append({**common, "seed": "", "run_id": "", "ours": MISSING,
                                 **dict.fromkeys(_TABLE7_NUMBERS, math.nan), "n_rounds": 0,
                                 "iqm_seeds": "", "missing": gap.describe()})
                    continue
                mine = policies[
                    (policies["algorithm"] == algorithm)
                    & (policies["scenario"] == scenario)
                    & (policies["metric"] == metric)
                ].sort_values(["seed", "run_id"])
                for policy in mine.itertuples(index=False):
                    rows.append({
                        **common,
                        "seed": int(policy.seed),
                        "run_id": policy.run_id,
                        "ours": fmt_interval(policy.ci_low, policy.ci_high),
                        "ours_mean": policy.mean,
                        "ours_low": policy.ci_low,
                        "ours_high": policy.ci_high,
                        "n_rounds": int(policy.n),
                        "iqm_seeds": fmt_iqm(cell, metric),
                        "ours_iqm": cell["iqm"],
                        "ours_iqm_low": cell["iqm_low"],
                        "ours_iqm_high": cell["iqm_high"],
                        "missing": "",
                    })
    frame = pd.DataFrame(rows)
    return ReportTable(
        name="table7",
        caption=(
            "Table 7. 95 % t-intervals per policy (one training seed) over its own evaluation "
            "rounds: mean ± t(0.975, n - 1) s / sqrt(n) (the paper's footnote: n = 10, t = "
            "2.262); iqm_seeds: IQM of the per-seed means across training seeds [95 % "
            "stratified bootstrap CI]."
        ),
        frame=frame,
        display_columns=(
            "scenario", "metric", "algorithm", "seed", "ours", "paper", "n_rounds",
            "iqm_seeds", "missing",
        ),
        provenance=Provenance.from_runs(runs, main["run_id"].unique()),
        missing=unique(missing),
    )


def _table10_paper_text(reference: pd.Series, metric: str) -> str:
    return fmt_metric(metric, reference["value"], 2)


def build_table10(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    training_scenario: str | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> ReportTable:
    """Table 10: TASRP and its five ablation variants per scenario and metric (clean)."""
    return _clean_per_scenario_table(
        evaluations, runs, pv.ABLATION_ALGORITHMS, pv.table10(), _table10_paper_text,
        {**_OURS_FIELDS, "paper_value": ("_paper", "value")},
        name="table10",
        caption=(
            "Table 10. Ablation study (clean observations): TASRP and its variants without the "
            "goal teacher, risk gating, dual-head residual, safety-cost critic, and gating + "
            "cost critic; statistics as in Table 6 (the paper prints no spread)."
        ),
        training_scenario=training_scenario,
        bootstrap_reps=bootstrap_reps,
        bootstrap_seed=bootstrap_seed,
    )


# --------------------------------------------------------------------------- cross-scenario tables


def _complete_scenarios(
    cells: pd.DataFrame, algorithm: str, noise: str, metric: str
) -> tuple[pd.DataFrame, MissingCell | None]:
    """The per-scenario cells of one (algorithm, noise, metric), and the gap if any
    scenario lacks them (metric-specific only when other metrics exist there)."""
    runs_cells = cells[(cells["algorithm"] == algorithm) & (cells["noise"] == noise)]
    mine = runs_cells[runs_cells["metric"] == metric]
    lacking = [s for s in pv.SCENARIO_ORDER if s not in set(mine["scenario"])]
    if not lacking:
        return mine, None
    unevaluated = [s for s in pv.SCENARIO_ORDER if s not in set(runs_cells["scenario"])]
    if len(unevaluated) == len(pv.SCENARIO_ORDER):
        return mine, missing_cell(algorithm, noise, None, None, "no evaluated runs")
    if lacking == unevaluated:
        reason = f"no evaluation on {', '.join(lacking)}"
        return mine, missing_cell(algorithm, noise, None, None, reason)
    unrecorded = [s for s in lacking if s not in unevaluated]
    reason = f"metric not recorded on {', '.join(unrecorded)}"
    if unevaluated:
        reason += f"; no evaluation on {', '.join(unevaluated)}"
    return mine, missing_cell(algorithm, noise, None, metric, reason)


def build_table2(
    evaluations: pd.DataFrame, runs: pd.DataFrame, training_scenario: str | None = None
) -> ReportTable:
    """Table 2: min-max over the three scenarios of each main method's cell value (clean)."""
    evaluations = select_evaluations(evaluations, runs, training_scenario)
    main = evaluations[
        evaluations["algorithm"].isin(pv.MAIN_ALGORITHMS) & (evaluations["noise"] == "clean")
    ]
    cells = scenario_cells(main, bootstrap_reps=0)
    paper = pv.table2()
    rows, missing = [], []
    for algorithm in pv.MAIN_ALGORITHMS:
        for metric in pv.METRICS:
            mine, gap = _complete_scenarios(cells, algorithm, "clean", metric)
            reference = lookup(paper, algorithm=algorithm, metric=metric)
            if gap:
                missing.append(gap)
                low = high = math.nan
                ours = MISSING
            else:
                low, high = float(mine["value"].min()), float(mine["value"].max())
                ours = f"{fmt_metric(metric, low)}–{fmt_metric(metric, high)}"
            rows.append(
                {
                    "algorithm": algorithm,
                    "metric": metric,
                    "ours": ours,
                    "paper": (
                        f"{fmt_metric(metric, reference['low'], 2)}–"
                        f"{fmt_metric(metric, reference['high'], 2)}"
                    ),
                    "missing": "" if gap is None else gap.describe(),
                    "ours_low": low,
                    "ours_high": high,
                    "paper_low": float(reference["low"]),
                    "paper_high": float(reference["high"]),
                }
            )
    return ReportTable(
        name="table2",
        caption=(
            "Table 2. Summary ranges (min–max over the three validation scenarios of the "
            "Table 6 cell values), clean observations."
        ),
        frame=pd.DataFrame(rows),
        display_columns=("algorithm", "metric", "ours", "paper", "missing"),
        provenance=Provenance.from_runs(runs, main["run_id"].unique()),
        missing=unique(missing),
    )


def build_table9(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    training_scenario: str | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> ReportTable:
    """Table 9: clean vs noisy, rates averaged over the three scenarios, collisions summed.

    A cell needs all three scenarios; the IQM across seeds pools (seed, scenario) scores
    with the bootstrap stratified by scenario (rates only).
    """
    evaluations = select_evaluations(evaluations, runs, training_scenario)
    chosen = evaluations[evaluations["algorithm"].isin(pv.NOISE_ALGORITHMS)]
    cells = scenario_cells(chosen, bootstrap_reps=0)
    paper = pv.table9()
    rows, missing = [], []
    for algorithm in pv.NOISE_ALGORITHMS:
        for noise in ("clean", "noisy"):
            for metric in pv.METRICS:
                mine, gap = _complete_scenarios(cells, algorithm, noise, metric)
                reference = lookup(paper, algorithm=algorithm, noise=noise, metric=metric)
                value, iqm_text, iqm_low, iqm_high = math.nan, "", math.nan, math.nan
                if gap:
                    missing.append(gap)
                else:
                    reduce = np.sum if metric in pv.COUNT_METRICS else np.mean
                    value = float(reduce(mine["value"].to_numpy()))
                    if metric not in pv.COUNT_METRICS:
                        iqm_text, iqm_low, iqm_high = _cross_scenario_iqm(
                            chosen, algorithm, noise, metric, bootstrap_reps, bootstrap_seed
                        )
                rows.append(
                    {
                        "algorithm": algorithm,
                        "noise": noise,
                        "metric": metric,
                        "ours": MISSING if gap else fmt_metric(metric, value),
                        "paper": fmt_metric(metric, reference["value"]),
                        "n_runs": int(mine["n_runs"].max()) if len(mine) else 0,
                        "iqm_seeds": iqm_text,
                        "missing": "" if gap is None else gap.describe(),
                        "ours_value": value,
                        "ours_iqm_low": iqm_low,
                        "ours_iqm_high": iqm_high,
                        "paper_value": float(reference["value"]),
                    }
                )
    return ReportTable(
        name="table9",
        caption=(
            "Table 9. Robustness under clean and noisy observations: rates averaged over the "
            "three validation scenarios, inter-UAV collisions summed over them."
        ),
        frame=pd.DataFrame(rows),
        display_columns=(
            "algorithm", "noise", "metric", "ours", "paper", "n_runs", "iqm_seeds", "missing",
        ),
        provenance=Provenance.from_runs(runs, chosen["run_id"].unique()),
        missing=unique(missing),
    )


def _cross_scenario_iqm(
    evaluations: pd.DataFrame, algorithm: str, noise: str, metric: str, reps: int, seed: int
) -> tuple[str, float, float]:
    """The cell's IQM across seeds as text, with its bootstrap CI (NaN without one)."""
    cell = evaluations[(evaluations["algorithm"] == algorithm) & (evaluations["noise"] == noise)]
    matrix, run_ids = stats.seed_score_matrix(cell, metric, pv.SCENARIO_ORDER)
    if len(run_ids) < 2:
        return "n/a (1 seed)", math.nan, math.nan
    if reps < 1:
        return f"{fmt(stats.iqm(matrix), 3)} (no bootstrap)", math.nan, math.nan
    low, high = stats.stratified_bootstrap_ci(matrix, reps=reps, seed=seed)
    return f"{fmt(stats.iqm(matrix), 3)} {fmt_interval(low, high)}", low, high


# --------------------------------------------------------------------------- Table 8


def build_table8(runs: pd.DataFrame, training_scenario: str | None = None) -> ReportTable:
    """Table 8: our training wall time and env steps/s beside the paper's A30 hours.

    Uses the clean runs of the five main methods with a positive wall time (the database
    stores 0 until a run has trained). Runs trained as a seed group, or by workers sharing
    a GPU, each count the whole wall time; the optional `device_time_s` column (wall time
    over the runs that shared the device) gives each run's device hours, and the ratio to
    MAPPO divides device hours where both are recorded for every run, else wall hours
    (marked "wall"); the paper's ratio divides by 30.55 h. An optional `env_steps_done`
    column is shown as the mean number of transitions trained, and an optional `num_envs`
    column as the env counts trained with, so that hours are compared at equal budgets and
    configurations.
    """
    require_columns(runs, RUN_COLUMNS, "runs")
    chosen = runs[
        runs["algorithm"].isin(pv.MAIN_ALGORITHMS)
        & (runs["noise"] == "clean")
        & (runs["wall_time_s"].fillna(0.0) > 0.0)
    ]
    if training_scenario is not None:
        chosen = chosen[chosen["scenario"] == training_scenario]
    paper = pv.table8().set_index("algorithm")
    hours = chosen.groupby("algorithm")["wall_time_s"].mean() / 3600.0
    device_hours = _device_hours(chosen)
    throughput = chosen.groupby("algorithm")["throughput"].mean()
    has_steps = "env_steps_done" in chosen.columns
    env_steps = chosen.groupby("algorithm")["env_steps_done"].mean() if has_steps else None
    rows, missing = [], []
    for algorithm in pv.MAIN_ALGORITHMS:
        mine = chosen[chosen["algorithm"] == algorithm]
        gap = None
        if mine.empty:
            gap = missing_cell(algorithm, "clean", None, None, "no finished run with a wall time")
            missing.append(gap)
        ours_hours = hours.get(algorithm, math.nan)
        rows.append(
            {
                "algorithm": algorithm,
                "ours_hours": MISSING if gap else fmt(ours_hours, 3),
                "ours_env_steps_per_s": (
                    MISSING if gap else fmt(throughput.get(algorithm, math.nan), 0)
                ),
                "ours_device_hours": (
                    MISSING if gap else _device_hours_text(device_hours, algorithm)
                ),
                "ours_ratio_to_mappo": (
                    MISSING if gap else _ratio_to_mappo_text(hours, device_hours, algorithm)
                ),
                "ours_env_steps": _env_steps_text(env_steps, algorithm, gap),
                "ours_num_envs": _num_envs_text(mine, gap),
                "paper_hours": f"{paper.loc[algorithm, 'hours']:.2f}",
                "paper_days": f"{paper.loc[algorithm, 'days']:.3f}",
                "paper_ratio_to_mappo": fmt(
                    paper.loc[algorithm, "hours"] / paper.loc["mappo", "hours"], 3
                ),
                "n_runs": len(mine),
                "devices": ", ".join(listed_values(mine, "devices", "device_name")),
                "missing": "" if gap is None else gap.describe(),
                "ours_hours_value": ours_hours,
                "ours_env_steps_per_s_value": throughput.get(algorithm, math.nan),
                "ours_device_hours_value": device_hours.get(algorithm, math.nan),
                "ours_env_steps_value": (
                    math.nan if env_steps is None else env_steps.get(algorithm, math.nan)
                ),
                "paper_hours_value": float(paper.loc[algorithm, "hours"]),
            }
        )
    return ReportTable(
        name="table8",
        caption=(
            "Table 8. Training wall time and device time (mean over runs, hours; device "
            "time is wall time over the runs that shared the GPU: the members of its run "
            "batch x the workers on the card) and throughput (env steps/s) beside the "
            "paper's times on one "
            f"{pv.TABLE8_DEVICE}; compare hours only for runs at the paper's budget "
            "(4.096e8 transitions)."
        ),
        frame=pd.DataFrame(rows),
        display_columns=(
            "algorithm", "ours_hours", "ours_device_hours", "ours_env_steps_per_s",
            "ours_ratio_to_mappo", "ours_env_steps", "ours_num_envs",
            "paper_hours", "paper_days", "paper_ratio_to_mappo", "n_runs", "devices", "missing",
        ),
        provenance=Provenance.from_runs(runs, chosen["run_id"].unique()),
        missing=unique(missing),
    )


def _device_hours(chosen: pd.DataFrame) -> pd.Series:
    """Mean device hours per algorithm, NaN where any of its runs has none recorded."""
    if "device_time_s" not in chosen.columns:
        return pd.Series(dtype=float)
    grouped = chosen.groupby("algorithm")["device_time_s"]
    complete = grouped.apply(lambda times: bool(times.notna().all()))
    return (grouped.mean() / 3600.0).where(complete)


def _device_hours_text(device_hours: pd.Series, algorithm: str) -> str:
    value = device_hours.get(algorithm, math.nan)
    return "not recorded" if math.isnan(value) else fmt(value, 3)


def _ratio_to_mappo_text(hours: pd.Series, device_hours: pd.Series, algorithm: str) -> str:
    """Device hours over MAPPO's where both are recorded, else wall hours, marked so."""
    mine, mappo = device_hours.get(algorithm, math.nan), device_hours.get("mappo", math.nan)
    if not (math.isnan(mine) or math.isnan(mappo)):
        return fmt(mine / mappo, 3)
    return f"{fmt(hours.get(algorithm, math.nan) / hours.get('mappo', math.nan), 3)} (wall)"


def _env_steps_text(
    env_steps: pd.Series | None, algorithm: str, gap: MissingCell | None
) -> str:
    if gap is not None:
        return MISSING
    return "n/a" if env_steps is None else fmt(env_steps.get(algorithm, math.nan), 0)


def _num_envs_text(mine: pd.DataFrame, gap: MissingCell | None) -> str:
    """The env counts the runs trained with (the paper's: 1,024), e.g. '1024' or '1024, 16384'."""
    if gap is not None:
        return MISSING
    if "num_envs" not in mine.columns:
        return "n/a"
    return ", ".join(str(int(n)) for n in sorted(mine["num_envs"].dropna().unique())) or "n/a"


def build_all_tables(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    training_scenario: str | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> dict[str, ReportTable]:
    """Every table, keyed by name (table2, table6, table7, table8, table9, table10)."""
    boot = {"bootstrap_reps": bootstrap_reps, "bootstrap_seed": bootstrap_seed}
    return {
        "table2": build_table2(evaluations, runs, training_scenario),
        "table6": build_table6(evaluations, runs, training_scenario, **boot),
        "table7": build_table7(evaluations, runs, training_scenario, **boot),
        "table8": build_table8(runs, training_scenario),
        "table9": build_table9(evaluations, runs, training_scenario, **boot),
        "table10": build_table10(evaluations, runs, training_scenario, **boot),
    }
