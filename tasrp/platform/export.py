"""Reading results out of the database as flat rows (for `tasrp export`, `runs list/show`).

Only finished runs (status `done`) count as results unless `include_unfinished` is set:
the rows of a running or failed attempt may be partial.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from typing import IO, Any

from sqlalchemy import Select, select

from tasrp.store.database import Database
from tasrp.store.schema import (
    Artifact,
    Attempt,
    Curve,
    Evaluation,
    Experiment,
    ExperimentRun,
    Run,
)

TABLES = ("runs", "evaluations", "curves", "attempts")
RUN_COLUMNS = (
    "id", "config_hash", "algorithm", "scenario", "noise", "seed", "status", "attempts",
    "max_attempts", "worker_id", "total_env_steps", "env_steps_done", "steps_per_second",
    "wall_time_s", "device_time_s", "git_commit", "git_dirty", "python_version", "device_kind",
    "device_name", "created_at", "started_at", "finished_at", "error",
)
EVALUATION_COLUMNS = (
    "scenario", "round", "instances", "success_rate", "obstacle_crash_rate",
    "boundary_crash_rate", "inter_uav_collisions", "time_to_first_capture", "captured_share",
    "mean_return", "mean_cost", "extras",
)
ATTEMPT_COLUMNS = (
    "number", "worker_id", "outcome", "started_at", "ended_at", "env_steps_start",
    "env_steps_end", "wall_time_s", "device_time_s", "git_commit", "git_dirty",
    "python_version", "device_kind", "device_name",
)
_RUN_KEY = ("algorithm", "scenario", "noise", "seed", "config_hash")
_RUN_IDENTITY = ("run_id", "algorithm", "train_scenario", "noise", "seed", "config_hash")
EXPORT_COLUMNS = {
    "runs": RUN_COLUMNS,
    "evaluations": (*_RUN_IDENTITY, *EVALUATION_COLUMNS),
    "curves": (*_RUN_IDENTITY, "env_step", "metric", "value"),
    "attempts": (*_RUN_IDENTITY, *ATTEMPT_COLUMNS),
}


def _scoped(
    query: Select[Any],
    experiment: str | None,
    include_unfinished: bool,
    filters: dict[str, Any] | None = None,
) -> Select[Any]:
    if experiment is not None:
        query = (
            query.join(ExperimentRun, ExperimentRun.run_id == Run.id)
            .join(Experiment, Experiment.id == ExperimentRun.experiment_id)
            .where(Experiment.name == experiment)
        )
    if not include_unfinished:
        query = query.where(Run.status == "done")
    for column, value in (filters or {}).items():
        if value is not None:
            query = query.where(getattr(Run, column) == value)
    return query


def run_rows(
    db: Database,
    experiment: str | None = None,
    *,
    include_unfinished: bool = True,
    filters: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One dict per run (RUN_COLUMNS); `filters` match Run columns (status, algorithm, ...)."""
    query = _scoped(select(Run), experiment, include_unfinished, filters).order_by(Run.id)
    with db.session(write=False) as session:
        runs = session.scalars(query).all()
    return [{column: getattr(run, column) for column in RUN_COLUMNS} for run in runs]


def _rows_with_identity(
    db: Database,
    model: type[Evaluation] | type[Attempt],
    columns: tuple[str, ...],
    order: tuple[Any, ...],
    experiment: str | None,
    include_unfinished: bool,
) -> list[dict[str, Any]]:
    """One dict per row of `model` (joined to its run): the run's identity, then `columns`."""
    query = _scoped(
        select(Run.id, *(getattr(Run, c) for c in _RUN_KEY), model).join(
            model, model.run_id == Run.id
        ),
        experiment,
        include_unfinished,
    ).order_by(Run.id, *order)
    with db.session(write=False) as session:
        rows = session.execute(query).all()
    return [
        {
            **dict(zip(_RUN_IDENTITY, identity, strict=True)),
            **{c: getattr(row, c) for c in columns},
        }
        for *identity, row in rows
    ]


def evaluation_rows(
    db: Database, experiment: str | None = None, *, include_unfinished: bool = False
) -> list[dict[str, Any]]:
    """One dict per (run, validation scenario, round): the run's identity, then the metrics.

    The training layout is `train_scenario`; `scenario` is the validation scenario.
    """
    order = (Evaluation.scenario, Evaluation.round)
    return _rows_with_identity(
        db, Evaluation, EVALUATION_COLUMNS, order, experiment, include_unfinished
    )


def curve_rows(
    db: Database, experiment: str | None = None, *, include_unfinished: bool = False
) -> list[dict[str, Any]]:
    """One dict per training-curve point, with the run's identity."""
    query = _scoped(
        select(Run.id, *(getattr(Run, c) for c in _RUN_KEY), Curve.env_step, Curve.metric,
               Curve.value).join(Curve, Curve.run_id == Run.id),
        experiment,
        include_unfinished,
    ).order_by(Run.id, Curve.metric, Curve.env_step)
    with db.session(write=False) as session:
        rows = session.execute(query).all()
    return [dict(zip(EXPORT_COLUMNS["curves"], row, strict=True)) for row in rows]


def attempt_rows(
    db: Database, experiment: str | None = None, *, include_unfinished: bool = False
) -> list[dict[str, Any]]:
    """One dict per attempt (claim) of a run, with the run's identity, in claim order."""
    return _rows_with_identity(
        db, Attempt, ATTEMPT_COLUMNS, (Attempt.number,), experiment, include_unfinished
    )


def table_rows(
    db: Database, table: str, experiment: str | None = None, *, include_unfinished: bool = False
) -> list[dict[str, Any]]:
    """Rows of `table` (one of TABLES)."""
    if table == "runs":
        return run_rows(db, experiment, include_unfinished=include_unfinished)
    if table == "evaluations":
        return evaluation_rows(db, experiment, include_unfinished=include_unfinished)
    if table == "curves":
        return curve_rows(db, experiment, include_unfinished=include_unfinished)
    if table == "attempts":
        return attempt_rows(db, experiment, include_unfinished=include_unfinished)
    raise ValueError(f"table {table!r} is not one of {TABLES}")


def find_run(db: Database, ref: str) -> int | None:
    """A run id from an id or a unique config-hash prefix (at least 6 hex digits)."""
    with db.session(write=False) as session:
        if ref.isdigit():
            return session.scalar(select(Run.id).where(Run.id == int(ref)))
        if len(ref) < 6:
            return None
        found = session.scalars(
            select(Run.id).where(Run.config_hash.startswith(ref.lower())).limit(2)
        ).all()
    return found[0] if len(found) == 1 else None


def run_details(db: Database, run_id: int) -> dict[str, Any]:
    """Everything stored about a run: columns, provenance, experiments, result summaries."""
    with db.session(write=False) as session:
        run = session.get(Run, run_id)
        experiments = session.scalars(
            select(Experiment.name)
            .join(ExperimentRun, ExperimentRun.experiment_id == Experiment.id)
            .where(ExperimentRun.run_id == run_id)
            .order_by(Experiment.name)
        ).all()
        evaluations = session.scalars(
            select(Evaluation).where(Evaluation.run_id == run_id)
            .order_by(Evaluation.scenario, Evaluation.round)
        ).all()
        metrics = session.execute(
            select(Curve.metric, Curve.env_step)
            .where(Curve.run_id == run_id)
            .order_by(Curve.metric, Curve.env_step)
        ).all()
        artifacts = session.scalars(
            select(Artifact).where(Artifact.run_id == run_id).order_by(Artifact.kind, Artifact.path)
        ).all()
        attempts = session.scalars(
            select(Attempt).where(Attempt.run_id == run_id).order_by(Attempt.number)
        ).all()
    by_scenario: dict[str, list[Evaluation]] = {}
    for evaluation in evaluations:
        by_scenario.setdefault(evaluation.scenario, []).append(evaluation)
    curve_points: dict[str, int] = {}
    for metric, _step in metrics:
        curve_points[metric] = curve_points.get(metric, 0) + 1
    return {
        **{column: getattr(run, column) for column in RUN_COLUMNS},
        "package_versions": run.package_versions,
        "config": json.loads(run.config_json),
        "experiments": list(experiments),
        "evaluation_means": {
            scenario: {
                "rounds": len(rows),
                **{
                    metric: sum(getattr(r, metric) for r in rows) / len(rows)
                    for metric in ("success_rate", "obstacle_crash_rate", "boundary_crash_rate",
                                   "inter_uav_collisions")
                },
            }
            for scenario, rows in by_scenario.items()
        },
        "curve_points": curve_points,
        "artifacts": [
            {"kind": a.kind, "path": a.path, "sha256": a.sha256, "size_bytes": a.size_bytes}
            for a in artifacts
        ],
        "attempts": [{column: getattr(a, column) for column in ATTEMPT_COLUMNS} for a in attempts],
    }


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, dict | list) else value


def write_csv(rows: Iterable[dict[str, Any]], out: IO[str], columns: Iterable[str]) -> int:
    """Rows as CSV (nested values as JSON text); returns the number of rows written."""
    rows = list(rows)
    writer = csv.DictWriter(out, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(v) for k, v in row.items()})
    return len(rows)


def write_json(rows: Iterable[dict[str, Any]], out: IO[str]) -> int:
    """Rows as one JSON array; returns the number of rows written."""
    rows = list(rows)
    json.dump(rows, out, indent=1)
    out.write("\n")
    return len(rows)
