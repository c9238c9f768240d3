"""The reads behind `tasrp status`, `tasrp run`'s progress and a worker's progress lines:
one short read transaction each.

`tasrp.platform.progress` turns these rows into its snapshot; nothing here renders.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select, distinct, func, select

from tasrp.store.clock import db_epoch
from tasrp.store.database import Database
from tasrp.store.schema import Attempt, Evaluation, Experiment, ExperimentRun, Run

# The run columns a status row carries, besides what `_run_query` derives.
RUN_PROGRESS_COLUMNS = (
    "id", "algorithm", "scenario", "noise", "seed", "status", "attempts", "max_attempts",
    "worker_id", "env_steps_done", "total_env_steps", "steps_per_second", "wall_time_s",
    "error", "config_json",
)


def status_rows(
    db: Database, experiment: str | None = None
) -> tuple[list[str], list[tuple[str, str, int]], list[dict[str, Any]]]:
    """(experiment names by id, (experiment, run status, count) per pair present, one
    `_run_query` dict per run of `experiment` (every run when None) by id).

    KeyError if `experiment` does not exist.
    """
    with db.session(write=False) as session:
        per_experiment = session.execute(
            select(Experiment.name, Run.status, func.count())
            .join(ExperimentRun, ExperimentRun.experiment_id == Experiment.id)
            .join(Run, Run.id == ExperimentRun.run_id)
            .group_by(Experiment.name, Run.status)
        ).all()
        names = session.scalars(select(Experiment.name).order_by(Experiment.id)).all()
        query = _run_query().order_by(Run.id)
        if experiment is not None:
            if experiment not in names:
                raise KeyError(experiment)
            query = query.join(ExperimentRun, ExperimentRun.run_id == Run.id).join(
                Experiment, Experiment.id == ExperimentRun.experiment_id
            ).where(Experiment.name == experiment)
        runs = [dict(row) for row in session.execute(query).mappings()]
    return list(names), [tuple(row) for row in per_experiment], runs


def run_status_row(db: Database, run_id: int) -> dict[str, Any]:
    """The `_run_query` dict of one run (what a worker logs of the run it holds).

    KeyError if there is no such run.
    """
    with db.session(write=False) as session:
        row = session.execute(_run_query().where(Run.id == run_id)).mappings().first()
    if row is None:
        raise KeyError(run_id)
    return dict(row)


def _run_query() -> Select[Any]:
    """A run's status row: RUN_PROGRESS_COLUMNS, `lease_left_s` (seconds to its lease's
    expiry, negative once expired, None without a lease), `attempt_env_steps_start`
    (env_steps_done when its open attempt started, None when none is open) and
    `scenarios_evaluated` (the distinct scenarios it has evaluation rows of)."""
    lease_left = (Run.lease_expires_at - db_epoch()).label("lease_left_s")
    attempt_start = (
        select(Attempt.env_steps_start)
        .where(Attempt.run_id == Run.id, Attempt.outcome == "running")
        .order_by(Attempt.number.desc())
        .limit(1)
        .correlate(Run)
        .scalar_subquery()
        .label("attempt_env_steps_start")
    )
    scenarios_evaluated = (
        select(func.count(distinct(Evaluation.scenario)))
        .where(Evaluation.run_id == Run.id)
        .correlate(Run)
        .scalar_subquery()
        .label("scenarios_evaluated")
    )
    columns = [getattr(Run, c) for c in RUN_PROGRESS_COLUMNS]
    return select(*columns, lease_left, attempt_start, scenarios_evaluated)
