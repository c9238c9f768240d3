"""The reads behind `tasrp export` and `tasrp runs list/show`: results as flat rows.

Only finished runs (status `done`) count as results unless `include_unfinished` is set:
the rows of a running or failed attempt may be partial. Each function opens one read-only
session and returns plain dicts and tuples; `tasrp.platform.export` writes them out.
"""

from __future__ import annotations

from typing import Any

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
    "number", "worker_id", "device_group", "outcome", "started_at", "ended_at", "env_steps_start",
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


def run_record(db: Database, run_id: int) -> dict[str, Any]:
    """Everything stored about a run, as plain rows: `run` (RUN_COLUMNS, `package_versions`,
    `config_json`), `experiments` (names, sorted), `evaluations` (EVALUATION_COLUMNS dicts by
    scenario and round), `curve_steps` ((metric, env_step) by metric and step), `artifacts`
    (kind, path, sha256, size_bytes dicts by kind and path), `attempts` (ATTEMPT_COLUMNS dicts
    in claim order)."""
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
        curve_steps = session.execute(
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
    return {
        "run": {
            column: getattr(run, column)
            for column in (*RUN_COLUMNS, "package_versions", "config_json")
        },
        "experiments": list(experiments),
        "evaluations": [{c: getattr(e, c) for c in EVALUATION_COLUMNS} for e in evaluations],
        "curve_steps": [tuple(step) for step in curve_steps],
        "artifacts": [
            {"kind": a.kind, "path": a.path, "sha256": a.sha256, "size_bytes": a.size_bytes}
            for a in artifacts
        ],
        "attempts": [{c: getattr(a, c) for c in ATTEMPT_COLUMNS} for a in attempts],
    }
