"""The report's reads: every SELECT `tasrp report` and `tasrp check` make, in one place.

Each function opens one read-only session and returns plain rows; `tasrp.report.data`
turns them into its frames. Only `done` runs' evaluations, curves and trajectory
artifacts are read: a queued, running or failed run's rows may be partial.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select

from tasrp.contract import TRAJECTORY_ARTIFACT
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

DONE = "done"
# The run columns that identify a run's cell in the report (besides its seed's place).
RUN_IDENTITY = ("algorithm", "scenario", "noise", "seed")


def runs_with_provenance(db: Database) -> tuple[list[Run], list[Any], list[Any]]:
    """(runs by id, (run_id, experiment name, spec path) by experiment name,
    (run_id, git_commit, git_dirty, device_name) per attempt, by run and claim order)."""
    membership = select(ExperimentRun.run_id, Experiment.name, Experiment.spec_path).join(
        Experiment, Experiment.id == ExperimentRun.experiment_id
    )
    attempt_columns = (Attempt.run_id, Attempt.git_commit, Attempt.git_dirty, Attempt.device_name)
    with db.session(write=False) as session:
        runs = list(session.scalars(select(Run).order_by(Run.id)).all())
        members = list(session.execute(membership.order_by(Experiment.name)).all())
        attempts = list(
            session.execute(
                select(*attempt_columns).order_by(Attempt.run_id, Attempt.number)
            ).all()
        )
    return runs, members, attempts


def done_evaluations(db: Database, metrics: Sequence[str]) -> list[tuple[Any, ...]]:
    """(run id, RUN_IDENTITY..., scenario, round, instances, metrics...) of done runs,
    ordered by run, validation scenario, round."""
    identity = [getattr(Run, c) for c in RUN_IDENTITY]
    columns = [getattr(Evaluation, c) for c in metrics]
    query = (
        select(Run.id, *identity, Evaluation.scenario, Evaluation.round, Evaluation.instances,
               *columns)
        .join(Evaluation, Evaluation.run_id == Run.id)
        .where(Run.status == DONE)
        .order_by(Run.id, Evaluation.scenario, Evaluation.round)
    )
    with db.session(write=False) as session:
        return [tuple(row) for row in session.execute(query).all()]


def done_curves(db: Database) -> list[tuple[Any, ...]]:
    """(run id, RUN_IDENTITY..., env_step, metric, value) of done runs without NULL values,
    ordered by run, metric, env step."""
    identity = [getattr(Run, c) for c in RUN_IDENTITY]
    query = (
        select(Run.id, *identity, Curve.env_step, Curve.metric, Curve.value)
        .join(Curve, Curve.run_id == Run.id)
        .where(Run.status == DONE, Curve.value.is_not(None))
        .order_by(Run.id, Curve.metric, Curve.env_step)
    )
    with db.session(write=False) as session:
        return [tuple(row) for row in session.execute(query).all()]


def done_trajectory_artifacts(db: Database) -> list[tuple[int, str, str, str]]:
    """(run id, stored path, sha256, the run's config JSON) of every trajectory artifact of
    a done run, by run and path."""
    query = (
        select(Artifact.run_id, Artifact.path, Artifact.sha256, Run.config_json)
        .join(Run, Run.id == Artifact.run_id)
        .where(Artifact.kind == TRAJECTORY_ARTIFACT, Run.status == DONE)
        .order_by(Artifact.run_id, Artifact.path)
    )
    with db.session(write=False) as session:
        return [tuple(row) for row in session.execute(query).all()]
