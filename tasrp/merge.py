"""Merging one results database into another: the finished runs of device sessions into the
committed results database (issue 7).

Only runs that are `done` move: their row (provenance, wall time, throughput), attempts
(each claim's worker, commit, device and time), curves, evaluations, experiment
memberships, and their `trajectory` artifacts, whose files are copied into
`artifact_dir/<config_hash>/` and recorded by a path relative to `artifact_root` (the
folder `tasrp report` runs from), so the target needs no GPU machine's paths. Final
training-state checkpoints are not carried (9 MB each at 1,024 envs, most of it env
state); a merged run keeps its policy only in the device session's own checkpoint folder.

A run is identified by its config hash. A done run already in the target is left alone, so
merging the same source twice changes nothing; a target run that is not done (queued by a
local `tasrp run`, say) is replaced by the source's finished one.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import delete, insert, select

from tasrp.jobs import TRAJECTORY_ARTIFACT
from tasrp.results import file_sha256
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


class MergeError(RuntimeError):
    """The source cannot be merged (a trajectory file missing or not what its row says)."""


@dataclass
class MergeReport:
    merged: list[str] = field(default_factory=list)  # config hashes newly written
    already_there: list[str] = field(default_factory=list)  # done in the target before
    not_done: int = 0  # source runs left behind (queued, running, failed)
    experiments: list[str] = field(default_factory=list)


def _columns(row: Any, exclude: tuple[str, ...] = ("id",)) -> dict[str, Any]:
    return {c.key: getattr(row, c.key) for c in row.__table__.columns if c.key not in exclude}


def _copy_trajectory(
    artifact: Artifact, config_hash: str, source_checkpoints: Path, artifact_dir: Path
) -> Path:
    """Copy a trajectory file (found at `source_checkpoints/<hash>/<name>`, the worker's
    layout, wherever the source machine kept it) into `artifact_dir/<hash>/<name>`."""
    name = Path(artifact.path).name
    source = source_checkpoints / config_hash / name
    if not source.is_file():
        raise MergeError(f"run {config_hash[:12]}: trajectory file {source} is missing")
    if file_sha256(source) != artifact.sha256:
        raise MergeError(f"run {config_hash[:12]}: {source} differs from its recorded sha256")
    destination = artifact_dir / config_hash / name
    destination.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source, destination)
    return destination


def _relative(path: Path, root: Path) -> str:
    try:
        return str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        raise MergeError(
            f"{path} is not inside {root}: trajectory paths are stored relative to it"
        ) from None


def merge_database(
    source: Database,
    target: Database,
    source_checkpoints: Path,
    artifact_dir: Path,
    artifact_root: Path,
) -> MergeReport:
    """Copy the done runs of `source` (with their results) into `target`.

    One transaction per run on the target, so an interrupted merge leaves whole runs only.
    """
    _relative(artifact_dir, artifact_root)  # fail before copying anything
    report = MergeReport()
    with source.session(write=False) as session:
        experiments = [
            _columns(e) | {"source_id": e.id} for e in session.scalars(select(Experiment))
        ]
        runs = list(session.scalars(select(Run).order_by(Run.id)))
        memberships = session.execute(
            select(ExperimentRun.experiment_id, ExperimentRun.run_id)
        ).all()
    experiment_names = {e["source_id"]: e["name"] for e in experiments}
    members: dict[int, list[str]] = {}
    for experiment_id, run_id in memberships:
        members.setdefault(run_id, []).append(experiment_names[experiment_id])

    with target.session() as session:
        for experiment in experiments:
            values = {k: v for k, v in experiment.items() if k != "source_id"}
            existing = session.scalar(select(Experiment).where(Experiment.name == values["name"]))
            if existing is None:
                session.execute(insert(Experiment), [values])
            elif values["updated_at"] > existing.updated_at:
                for key, value in values.items():
                    setattr(existing, key, value)
            report.experiments.append(values["name"])

    with target.session(write=False) as session:
        done_in_target = set(session.scalars(select(Run.config_hash).where(Run.status == "done")))

    for run in runs:
        if run.status != "done":
            report.not_done += 1
            continue
        if run.config_hash in done_in_target:  # nothing to read or copy again
            report.already_there.append(run.config_hash)
            continue
        with source.session(write=False) as session:
            curves = [
                _columns(c, ("id", "run_id"))
                for c in session.scalars(select(Curve).where(Curve.run_id == run.id))
            ]
            evaluations = [
                _columns(e, ("id", "run_id"))
                for e in session.scalars(select(Evaluation).where(Evaluation.run_id == run.id))
            ]
            attempts = [
                _columns(a, ("id", "run_id"))
                for a in session.scalars(select(Attempt).where(Attempt.run_id == run.id))
            ]
            artifacts = list(
                session.scalars(
                    select(Artifact).where(
                        Artifact.run_id == run.id, Artifact.kind == TRAJECTORY_ARTIFACT
                    )
                )
            )
        copied = [
            (
                artifact,
                _copy_trajectory(artifact, run.config_hash, source_checkpoints, artifact_dir),
            )
            for artifact in artifacts
        ]
        with target.session() as session:
            existing = session.scalar(select(Run).where(Run.config_hash == run.config_hash))
            if existing is not None and existing.status == "done":  # a concurrent merge won
                report.already_there.append(run.config_hash)
                continue
            if existing is not None:
                session.execute(delete(Run).where(Run.id == existing.id))
            run_id = session.scalar(insert(Run).values(_columns(run)).returning(Run.id))
            if curves:
                session.execute(insert(Curve), [c | {"run_id": run_id} for c in curves])
            if evaluations:
                session.execute(insert(Evaluation), [e | {"run_id": run_id} for e in evaluations])
            if attempts:
                session.execute(insert(Attempt), [a | {"run_id": run_id} for a in attempts])
            for artifact, path in copied:
                row = _columns(artifact, ("id", "run_id")) | {
                    "run_id": run_id,
                    "path": _relative(path, artifact_root),
                }
                session.execute(insert(Artifact), [row])
            experiment_ids = session.scalars(
                select(Experiment.id).where(Experiment.name.in_(members.get(run.id, [])))
            ).all()
            if experiment_ids:
                session.execute(
                    insert(ExperimentRun),
                    [{"experiment_id": e, "run_id": run_id} for e in experiment_ids],
                )
            report.merged.append(run.config_hash)
    return report
