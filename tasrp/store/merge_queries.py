"""The reads and writes of `tasrp db merge`: the source database's tables, the target's
lookups, and a merged run's rows.

Each function works in the session it is handed, so `tasrp.platform.merge` keeps every
transaction where it is; rows come and go as plain dicts of column values.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import delete, insert, select, update
from sqlalchemy.orm import Session

from tasrp.store.schema import (
    Artifact,
    Attempt,
    Curve,
    Evaluation,
    Experiment,
    ExperimentRun,
    Run,
)

# Columns a run's own rows carry in the source but not into the target (new ids there).
CHILD_KEYS = ("id", "run_id")
# A run's own tables, in the order they are read.
RUN_TABLES: dict[str, type[Curve] | type[Evaluation] | type[Attempt] | type[Artifact]] = {
    "curves": Curve, "evaluations": Evaluation, "attempts": Attempt, "artifacts": Artifact,
}


def _columns(row: Any, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    return {c.key: getattr(row, c.key) for c in row.__table__.columns if c.key not in exclude}


def source_tables(
    session: Session,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[tuple[Any, Any]]]:
    """(every experiment's columns, every run's columns by id, (experiment_id, run_id) of
    every membership), ids included."""
    experiments = [_columns(e) for e in session.scalars(select(Experiment))]
    runs = [_columns(r) for r in session.scalars(select(Run).order_by(Run.id))]
    memberships = session.execute(select(ExperimentRun.experiment_id, ExperimentRun.run_id))
    return experiments, runs, [tuple(m) for m in memberships.all()]


def rows_of_run(
    session: Session, run_id: int, tables: tuple[str, ...] = tuple(RUN_TABLES)
) -> dict[str, list[dict[str, Any]]]:
    """The run's rows of each of `tables` (keys of RUN_TABLES), each row's columns without its
    id and run_id."""
    return {
        table: [
            _columns(row, CHILD_KEYS)
            for row in session.scalars(
                select(RUN_TABLES[table]).where(RUN_TABLES[table].run_id == run_id)
            )
        ]
        for table in tables
    }


def experiment_named(session: Session, name: str) -> dict[str, Any] | None:
    """The experiment's columns (id included), None when there is none of that name."""
    experiment = session.scalar(select(Experiment).where(Experiment.name == name))
    return None if experiment is None else _columns(experiment)


def insert_experiment(session: Session, values: dict[str, Any]) -> None:
    session.execute(insert(Experiment), [values])


def update_experiment(session: Session, experiment_id: int, values: dict[str, Any]) -> None:
    session.execute(update(Experiment).where(Experiment.id == experiment_id).values(values))


def run_with_hash(session: Session, config_hash: str) -> dict[str, Any] | None:
    """The run's columns (id included), None when no run has that config hash."""
    run = session.scalar(select(Run).where(Run.config_hash == config_hash))
    return None if run is None else _columns(run)


def done_config_hashes(session: Session) -> set[str]:
    return set(session.scalars(select(Run.config_hash).where(Run.status == "done")))


def delete_run(session: Session, run_id: int) -> None:
    """The run and (by their foreign keys' cascade) every row of it."""
    session.execute(delete(Run).where(Run.id == run_id))


def insert_run(session: Session, columns: dict[str, Any]) -> int:
    """A new run row; returns its id."""
    return int(session.scalar(insert(Run).values(columns).returning(Run.id)))


def insert_run_rows(
    session: Session,
    run_id: int,
    curves: list[dict[str, Any]],
    evaluations: list[dict[str, Any]],
    attempts: list[dict[str, Any]],
) -> None:
    """A run's curves, evaluations and attempts (rows without run_id)."""
    for model, rows in ((Curve, curves), (Evaluation, evaluations), (Attempt, attempts)):
        if rows:
            session.execute(insert(model), [row | {"run_id": run_id} for row in rows])


def insert_artifact(session: Session, run_id: int, row: dict[str, Any]) -> None:
    session.execute(insert(Artifact), [row | {"run_id": run_id}])


def experiment_names_of(session: Session, run_id: int) -> list[str]:
    """The names of the experiments the run belongs to."""
    return list(session.scalars(
        select(Experiment.name).join(ExperimentRun, ExperimentRun.experiment_id == Experiment.id)
        .where(ExperimentRun.run_id == run_id).order_by(Experiment.name)
    ))


def add_to_experiments(session: Session, run_id: int, names: list[str]) -> None:
    """Memberships of the run in those of the named experiments that exist and do not hold
    it yet."""
    held = set(session.scalars(
        select(ExperimentRun.experiment_id).where(ExperimentRun.run_id == run_id)
    ))
    experiment_ids = [
        e for e in session.scalars(select(Experiment.id).where(Experiment.name.in_(names)))
        if e not in held
    ]
    if experiment_ids:
        session.execute(
            insert(ExperimentRun),
            [{"experiment_id": e, "run_id": run_id} for e in experiment_ids],
        )
