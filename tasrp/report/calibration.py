"""The validation-protocol calibration table: one row per run, its rates, its training
diagnostics and whether it meets the calibration's targets (docs/training.md)."""

from __future__ import annotations

import json
import math

import pandas as pd

from tasrp.report import paper_values as pv
from tasrp.report.cells import (
    fmt,
    require_columns,
    select_evaluations,
    unique,
)
from tasrp.report.table_types import (
    GRID_FILES,
    MISSING,
    MissingCell,
    Provenance,
    ReportTable,
)

# Issue 30's targets for the validation-protocol calibration: inter-UAV collisions in at
# most 0.5 % of episodes for every algorithm, a policy std below the action range (item
# 1), lambda_c inside (0, cap) for most of training (item 2), and TASRP's success at
# least, its obstacle crashes below, those of the previous calibration.
CALIBRATION_COLLISION_SHARE_MAX = 0.005
CALIBRATION_STD_MAX = 1.0
CALIBRATION_LAMBDA_INSIDE_MIN = 0.5
CALIBRATION_TASRP_SUCCESS_MIN = {"random": 0.75, "blocking": 0.71, "gate": 0.68}
CALIBRATION_TASRP_OBSTACLE_BEFORE = {"random": 0.32, "blocking": 0.35, "gate": 0.40}
NOT_RECORDED = "not recorded"
_CALIBRATION_RATES = {
    "success": "success_rate",
    "obstacle": "obstacle_crash_rate",
    "boundary": "boundary_crash_rate",
}


def _final_value(curves: pd.DataFrame, run_id: object, metric: str) -> float:
    """The last logged value of a run's curve, NaN when it has none."""
    mine = curves[(curves["run_id"] == run_id) & (curves["metric"] == metric)]
    return math.nan if mine.empty else float(mine.sort_values("env_step")["value"].iloc[-1])


def _lambda_cap(run: pd.Series) -> float:
    """The run's multiplier cap (tasrp.lagrange_max of its stored config; 10 by default)."""
    config = json.loads(run["cell_config"]) if "cell_config" in run.index else {}
    return float(config.get("tasrp", {}).get("lagrange_max", 10.0))


def _calibration_checks(row: dict, algorithm: str) -> list[str]:
    """'ok' / 'FAIL' per target for one run's row (`build_calibration_table`)."""

    def verdict(name: str, holds: bool | None) -> str:
        outcome = NOT_RECORDED if holds is None else "ok" if holds else "FAIL"
        return f"{name}: {outcome}"

    share = row["collision_share"]
    checks = [verdict("collisions <= 0.5 %",
                      None if math.isnan(share) else share <= CALIBRATION_COLLISION_SHARE_MAX)]
    std = row["final_policy_std"]
    checks.append(verdict("std < 1", None if math.isnan(std) else std < CALIBRATION_STD_MAX))
    if algorithm in pv.LAGRANGIAN_ALGORITHMS:
        inside = row["lambda_c_inside_share"]
        checks.append(verdict(
            "lambda_c in (0, cap) mostly",
            None if math.isnan(inside) else inside > CALIBRATION_LAMBDA_INSIDE_MIN,
        ))
    if algorithm == "tasrp":
        for scenario in pv.SCENARIO_ORDER:
            success, obstacle = row[f"{scenario}_success"], row[f"{scenario}_obstacle"]
            checks.append(verdict(
                f"{scenario} success >= {CALIBRATION_TASRP_SUCCESS_MIN[scenario]}",
                None if math.isnan(success)
                else success >= CALIBRATION_TASRP_SUCCESS_MIN[scenario],
            ))
            checks.append(verdict(
                f"{scenario} obstacle < {CALIBRATION_TASRP_OBSTACLE_BEFORE[scenario]}",
                None if math.isnan(obstacle)
                else obstacle < CALIBRATION_TASRP_OBSTACLE_BEFORE[scenario],
            ))
    return checks


def build_calibration_table(
    evaluations: pd.DataFrame,
    runs: pd.DataFrame,
    curves: pd.DataFrame,
    training_scenario: str | None = None,
) -> ReportTable:
    """The validation-protocol calibration (issue 30): one row per run of `runs`.

    `evaluations` `[rows, EVALUATION_COLUMNS + instances]` and `curves` `[points, run_id,
    env_step, metric, value]` of those runs only (the caller passes validation-protocol
    runs). Per scenario: success / obstacle / boundary rates (mean over rounds) and the
    share of episodes that ended in an inter-UAV collision (collisions / instances over
    the rounds); the final `policy_std` and `entropy` curve values; lambda_c's final value
    and the share of its curve points inside (0, cap); a `check` against the targets
    (CALIBRATION_*). A main algorithm without a run keeps one MISSING row.
    """
    evaluations = select_evaluations(evaluations, runs, training_scenario)
    require_columns(evaluations, ("instances",), "evaluation")
    chosen = runs[runs["run_id"].isin(evaluations["run_id"].unique())]
    present = [a for a in chosen["algorithm"].unique() if a not in pv.MAIN_ALGORITHMS]
    rows, missing = [], []
    for algorithm in (*pv.MAIN_ALGORITHMS, *sorted(present)):
        mine = chosen[chosen["algorithm"] == algorithm].sort_values(["seed", "run_id"])
        if mine.empty:
            gap = MissingCell(algorithm, "clean", None, None, "no validation-protocol run",
                              GRID_FILES["calibration"])
            missing.append(gap)
            rows.append({"run_id": "", "algorithm": algorithm, "seed": "", "noise": "clean",
                         "check": MISSING, "missing": gap.describe()})
            continue
        for run in mine.to_dict("records"):
            rows.append(_calibration_row(run, evaluations, curves, missing))
    texts = [*pv.SCENARIO_ORDER, "policy_std", "entropy", "lambda_c"]
    numbers = [*(f"{s}_{part}" for s in pv.SCENARIO_ORDER
                 for part in (*_CALIBRATION_RATES, "collisions")),
               "collision_share", "final_policy_std", "final_entropy", "final_lambda_c",
               "lambda_c_inside_share"]
    frame = pd.DataFrame(rows).reindex(
        columns=["run_id", "algorithm", "seed", "noise", *numbers, *texts, "check", "missing"]
    )
    frame[texts] = frame[texts].astype(object).fillna(MISSING)
    return ReportTable(
        name="calibration",
        caption=(
            "Calibration on the validation protocol (its episodes are disjoint from the test "
            "protocol's of Tables 6-10). Per scenario: success / obstacle crash / boundary "
            "crash rates, and the share of episodes ending in an inter-UAV collision. policy_std, "
            "entropy: last training-curve values; lambda_c: last value, and the share of its "
            "curve points inside (0, cap). check: targets of issue 30 (collisions <= 0.5 % "
            "of episodes; std < 1; lambda_c inside (0, cap) for over half the points; "
            "TASRP's success >= 0.75 / 0.71 / 0.68 and obstacle crashes < 0.32 / 0.35 / "
            "0.40, random / blocking / gate)."
        ),
        frame=frame,
        display_columns=("run_id", "algorithm", "seed", *texts, "check", "missing"),
        provenance=Provenance.from_runs(runs, chosen["run_id"].unique()),
        missing=unique(missing),
    )


def _calibration_row(
    run: dict, evaluations: pd.DataFrame, curves: pd.DataFrame, missing: list[MissingCell]
) -> dict:
    """One run's row of the calibration table (numbers and display texts)."""
    algorithm, run_id = run["algorithm"], run["run_id"]
    mine = evaluations[evaluations["run_id"] == run_id]
    row: dict = {"run_id": run_id, "algorithm": algorithm, "seed": run["seed"],
                 "noise": run["noise"]}
    gaps = []
    collisions = instances = 0
    for scenario in pv.SCENARIO_ORDER:
        rounds = mine[mine["scenario"] == scenario]
        if rounds.empty:
            gap = MissingCell(algorithm, run["noise"], scenario, None,
                              f"run {run_id} not evaluated on this scenario",
                              GRID_FILES["calibration"])
            missing.append(gap)
            gaps.append(gap.describe())
            row.update({f"{scenario}_{part}": math.nan
                        for part in (*_CALIBRATION_RATES, "collisions")})
            row[scenario] = MISSING
            continue
        for part, metric in _CALIBRATION_RATES.items():
            row[f"{scenario}_{part}"] = float(rounds[metric].mean())
        share = float(rounds["inter_uav_collisions"].sum() / rounds["instances"].sum())
        row[f"{scenario}_collisions"] = share
        collisions += int(rounds["inter_uav_collisions"].sum())
        instances += int(rounds["instances"].sum())
        row[scenario] = " / ".join(
            [*(fmt(row[f"{scenario}_{part}"], 3) for part in _CALIBRATION_RATES),
             f"{100 * share:.2f} %"]
        )
    row["collision_share"] = collisions / instances if instances else math.nan
    for metric in ("policy_std", "entropy", "lambda_c"):
        row[f"final_{metric}"] = _final_value(curves, run_id, metric)
    lambdas = curves[(curves["run_id"] == run_id) & (curves["metric"] == "lambda_c")]["value"]
    cap = _lambda_cap(pd.Series(run))
    inside = ((lambdas > 0.0) & (lambdas < cap)).mean() if len(lambdas) else math.nan
    row["lambda_c_inside_share"] = float(inside)
    row["policy_std"] = _recorded(row["final_policy_std"], 3)
    row["entropy"] = _recorded(row["final_entropy"], 3)
    if len(lambdas):
        row["lambda_c"] = (f"{fmt(row['final_lambda_c'], 3)} (inside (0, {cap:g}): "
                                f"{100 * inside:.0f} % of points)")
    elif algorithm in pv.LAGRANGIAN_ALGORITHMS:
        row["lambda_c"] = NOT_RECORDED
    else:
        row["lambda_c"] = "none (no multiplier)"
    row["check"] = "; ".join(_calibration_checks(row, algorithm))
    row["missing"] = "; ".join(gaps)
    return row


def _recorded(value: float, digits: int) -> str:
    return NOT_RECORDED if math.isnan(value) else fmt(value, digits)
