"""Merging one results database into another: the finished runs of device sessions into the
committed results database.

Only runs that are `done` move: their row (provenance, wall time, throughput), attempts
(each claim's worker, commit, device and time), curves, evaluations, experiment
memberships, and their `policy` and `trajectory` artifacts (`CARRIED_KINDS`), whose files
are copied into `artifact_dir/<config_hash>/` and recorded by a path relative to
`artifact_root` (the folder `tasrp report` and `tasrp evaluate` run from), so the target
needs no GPU machine's paths. Final training-state checkpoints are not carried (large, and
most of each is env state): the policy file is what a merged run keeps to be re-evaluated.

A run is identified by its config hash. A done run already in the target is left alone, so
merging the same source twice changes nothing; a target run that is not done (queued by a
local `tasrp run`, say) is replaced by the source's finished one, which joins the replaced
run's experiments as well as its own; a run left alone joins the source's experiments too.
A source may lack the files of a run that is already done in the target (a device state
pruned after it was merged, scripts/device_state.py `prune`): such a run is left alone as
well; any other missing file refuses the merge before anything is written.

Nothing is trusted from the source (docs/platform.md, "Failure modes"): every identity is
checked (config hashes are 64 lowercase hex digits and the sha256 of their config JSON, ids
are integers, artifact kinds are known), every destination is resolved and must lie inside
`artifact_dir`, and all of the source is read and checked (`read_source`) before the target
is opened or any file is copied (`merge_into`). Conflicts are refused: a run done in both
databases with different curves or evaluations (unless `prefer` picks a side), an experiment
whose spec differs, a done run without evaluations.
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from sqlalchemy.exc import DatabaseError

from tasrp.config import is_config_hash
from tasrp.contract import ARTIFACT_KINDS, POLICY_ARTIFACT, TRAJECTORY_ARTIFACT, file_sha256
from tasrp.store.database import Database
from tasrp.store.merge_queries import (
    add_to_experiments,
    delete_run,
    done_config_hashes,
    experiment_named,
    experiment_names_of,
    insert_artifact,
    insert_experiment,
    insert_run,
    insert_run_rows,
    rows_of_run,
    run_with_hash,
    source_tables,
    update_experiment,
)

# The artifact kinds whose files a merge copies (the checkpoint's row and file stay behind).
CARRIED_KINDS = (POLICY_ARTIFACT, TRAJECTORY_ARTIFACT)
Prefer = Literal["source", "target"]


class MergeError(RuntimeError):
    """The merge cannot be done: a source file missing or not what its row says, a source
    database that cannot be read (exit 1)."""


class MergeRefusedError(MergeError):
    """The source is bad input or conflicts with the target (exit 2)."""


@dataclass
class MergeReport:
    merged: list[str] = field(default_factory=list)  # config hashes newly written
    already_there: list[str] = field(default_factory=list)  # done in the target before
    not_done: int = 0  # source runs left behind (queued, running, failed)
    experiments: list[str] = field(default_factory=list)
    kept_target: list[str] = field(default_factory=list)  # conflicts resolved by --prefer target


@dataclass
class SourceRun:
    """One done source run, read and checked: its rows and its carried files."""

    columns: dict[str, Any]
    curves: list[dict[str, Any]]
    evaluations: list[dict[str, Any]]
    attempts: list[dict[str, Any]]
    files: list[tuple[dict[str, Any], Path, Path]]  # artifact row, source, destination
    experiments: list[str]
    missing: list[str] = field(default_factory=list)  # carried files absent from the source

    @property
    def config_hash(self) -> str:
        return self.columns["config_hash"]


@dataclass
class MergePlan:
    """Everything `merge_into` writes, read from the source and checked by `read_source`."""

    experiments: list[dict[str, Any]]
    runs: list[SourceRun]
    not_done: int
    artifact_root: Path

    def first_missing(self) -> str | None:
        """The first carried file absent from the source, with its run; None when all are
        there. Such a run merges only into a target where it is done already."""
        pruned = (r for r in self.runs if r.missing)
        return next((f"run {r.config_hash[:12]}: {r.missing[0]} is missing" for r in pruned), None)


def _shown(value: Any) -> str:
    return repr(value if not isinstance(value, str) else value[:80])


def _is_id(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _inside(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


def _relative(path: Path, root: Path) -> str:
    try:
        return str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        raise MergeError(
            f"{path} is not inside {root}: artifact paths are stored relative to it"
        ) from None


def _check_run(run: dict[str, Any]) -> None:
    """The run's identity (its columns), before it names anything on disk."""
    run_id, config_hash = run["id"], run["config_hash"]
    if not _is_id(run_id):
        raise MergeRefusedError(f"source run id {_shown(run_id)} is not an integer")
    if not is_config_hash(config_hash):
        raise MergeRefusedError(
            f"source run {run_id}: config_hash {_shown(config_hash)} is not 64 lowercase "
            "hex digits"
        )
    if hashlib.sha256(str(run["config_json"]).encode()).hexdigest() != config_hash:
        raise MergeRefusedError(
            f"source run {run_id}: config_hash {config_hash[:12]} is not the sha256 of its "
            "config_json"
        )


def _carried_file(
    artifact: dict[str, Any], config_hash: str, source_checkpoints: Path, artifact_dir: Path
) -> tuple[dict[str, Any], Path, Path]:
    """A carried file's row (`artifact`, without ids), where the worker left it
    (`source_checkpoints/<hash>/<name>`, wherever the source machine kept it) and where it
    goes (`artifact_dir/<hash>/<name>`). The source file may be missing (`SourceRun.missing`);
    one that exists must match its recorded sha256."""
    name = Path(str(artifact["path"])).name
    label = f"run {config_hash[:12]}"
    if name in ("", ".", ".."):
        raise MergeRefusedError(f"{label}: artifact path {_shown(artifact['path'])} names no file")
    source = source_checkpoints / config_hash / name
    destination = artifact_dir / config_hash / name
    if not _inside(destination, artifact_dir):  # e.g. a symlinked <hash> folder
        raise MergeRefusedError(f"{label}: {destination} resolves outside {artifact_dir}")
    if source.is_file() and file_sha256(source) != artifact["sha256"]:
        raise MergeError(f"{label}: {source} differs from its recorded sha256")
    return artifact, source, destination


def read_source(
    source: Database, source_checkpoints: Path, artifact_dir: Path, artifact_root: Path
) -> MergePlan:
    """Read and check every done run of `source`; raises MergeRefusedError / MergeError before
    anything is written anywhere."""
    _relative(artifact_dir, artifact_root)
    try:
        return _read_source(source, source_checkpoints, artifact_dir, artifact_root)
    except DatabaseError as err:  # e.g. "database disk image is malformed"
        reason = str(getattr(err, "orig", err)).splitlines()[0]
        raise MergeError(
            f"cannot read the source database {source.url}: {source.redact(reason)}; "
            "merge from an intact copy"
        ) from None


def _read_source(
    source: Database, source_checkpoints: Path, artifact_dir: Path, artifact_root: Path
) -> MergePlan:
    with source.session(write=False) as session:
        experiments, runs, memberships = source_tables(session)
    experiment_names = {e.pop("id"): e["name"] for e in experiments}
    members: dict[int, list[str]] = {}
    for experiment_id, run_id in memberships:
        if experiment_id not in experiment_names:
            shown = _shown(experiment_id)
            raise MergeRefusedError(f"a source membership names no experiment ({shown})")
        members.setdefault(run_id, []).append(experiment_names[experiment_id])

    plan = MergePlan(experiments, [], 0, artifact_root)
    for run in runs:
        if run["status"] != "done":
            plan.not_done += 1
            continue
        _check_run(run)
        run_id, config_hash = run["id"], run["config_hash"]
        with source.session(write=False) as session:
            rows = rows_of_run(session, run_id)
        if not rows["evaluations"]:
            raise MergeRefusedError(
                f"source run {run_id} ({config_hash[:12]}) is done but has no evaluations"
            )
        artifacts = rows["artifacts"]
        unknown = sorted({str(a["kind"]) for a in artifacts} - set(ARTIFACT_KINDS))
        if unknown:
            raise MergeRefusedError(
                f"source run {run_id}: artifact kinds {unknown} are not among {ARTIFACT_KINDS}"
            )
        carried = [
            _carried_file(a, config_hash, source_checkpoints, artifact_dir)
            for a in artifacts
            if a["kind"] in CARRIED_KINDS
        ]
        columns = {key: value for key, value in run.items() if key != "id"}
        plan.runs.append(
            SourceRun(
                columns, rows["curves"], rows["evaluations"], rows["attempts"],
                [f for f in carried if f[1].is_file()], members.get(run_id, []),
                [f"{f[0]['kind']} file {f[1]}" for f in carried if not f[1].is_file()],
            )
        )
    return plan


def _metrics(curves: list[dict[str, Any]], evaluations: list[dict[str, Any]]) -> Any:
    """A run's results in a comparable form (rows sorted by their natural keys)."""
    return (
        sorted(curves, key=lambda c: (c["env_step"], c["metric"])),
        sorted(evaluations, key=lambda e: (e["scenario"], e["round"])),
    )


def _target_metrics(session: Any, run_id: int) -> Any:
    rows = rows_of_run(session, run_id, ("curves", "evaluations"))
    return _metrics(rows["curves"], rows["evaluations"])


def _check_target(plan: MergePlan, target: Database, prefer: Prefer | None) -> dict[str, Prefer]:
    """Refuse conflicts with the target; returns each conflicting run's side (`prefer`)."""
    conflicts: dict[str, Prefer] = {}
    with target.session(write=False) as session:
        for experiment in plan.experiments:
            existing = experiment_named(session, experiment["name"])
            if existing is not None and existing["spec_yaml"] != experiment["spec_yaml"]:
                raise MergeRefusedError(
                    f"experiment {experiment['name']!r} has another spec in {target.url}: an "
                    "experiment holds exactly the cells of its spec; rename the grid in the "
                    "source or merge into another database"
                )
        for run in plan.runs:
            existing = run_with_hash(session, run.config_hash)
            done = existing is not None and existing["status"] == "done"
            if done and _target_metrics(session, existing["id"]) != _metrics(
                run.curves, run.evaluations
            ):
                if prefer is None:
                    raise MergeRefusedError(
                        f"run {run.config_hash[:12]} is done in both databases with different "
                        "curves or evaluations: pass --prefer source or --prefer target"
                    )
                conflicts[run.config_hash] = prefer
            if run.missing and (not done or conflicts.get(run.config_hash) == "source"):
                raise MergeError(
                    f"run {run.config_hash[:12]}: {run.missing[0]} is missing and the run is "
                    f"not done in {target.url}"
                )
    return conflicts


def _copy_files(runs: list[SourceRun]) -> list[Path]:
    """Copy the runs' carried files; on a failure remove what this call created, then raise."""
    created: list[Path] = []
    try:
        for run in runs:
            for _, source, destination in run.files:
                if not destination.exists():
                    created.append(destination)
                destination.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, destination)
    except OSError as err:
        for path in created:
            path.unlink(missing_ok=True)
        raise MergeError(f"cannot copy an artifact file: {err}") from None
    return created


def merge_into(plan: MergePlan, target: Database, prefer: Prefer | None = None) -> MergeReport:
    """Write a checked plan into `target`: conflicts first (nothing written if any), then the
    experiments, the carried files, and one transaction per run, so an interrupted merge
    leaves whole runs only."""
    conflicts = _check_target(plan, target, prefer)
    replace = {h for h, side in conflicts.items() if side == "source"}
    report = MergeReport(not_done=plan.not_done)
    with target.session() as session:
        for values in plan.experiments:
            existing = experiment_named(session, values["name"])
            if existing is None:
                insert_experiment(session, values)
            elif values["updated_at"] > existing["updated_at"]:
                update_experiment(session, existing["id"], values)
            report.experiments.append(values["name"])

    with target.session(write=False) as session:
        done_in_target = done_config_hashes(session)
    todo, left_alone = [], []
    for run in plan.runs:
        if run.config_hash in done_in_target and run.config_hash not in replace:
            kept = report.kept_target if run.config_hash in conflicts else report.already_there
            kept.append(run.config_hash)
            left_alone.append(run)
        else:
            todo.append(run)
    _join_experiments(left_alone, target)
    created = _copy_files(todo)
    try:
        _write_runs(todo, target, replace, plan.artifact_root, report)
    except BaseException:  # the files of runs not written go too
        written = set(report.merged)
        for run in todo:
            if run.config_hash not in written:
                for _, _, destination in run.files:
                    if destination in created:
                        destination.unlink(missing_ok=True)
        raise
    return report


def _join_experiments(kept: list[SourceRun], target: Database) -> None:
    """A run kept as the target has it joins the source's grids that hold it there too."""
    with target.session() as session:
        for run in kept:
            existing = run_with_hash(session, run.config_hash)
            if existing is not None:
                add_to_experiments(session, existing["id"], run.experiments)


def _write_runs(
    todo: list[SourceRun], target: Database, replace: set[str], artifact_root: Path,
    report: MergeReport,
) -> None:
    for run in todo:
        with target.session() as session:
            existing = run_with_hash(session, run.config_hash)
            if (
                existing is not None
                and existing["status"] == "done"
                and run.config_hash not in replace
            ):  # a concurrent merge won
                report.already_there.append(run.config_hash)
                continue
            experiments = list(run.experiments)
            if existing is not None:
                # The replaced run's grids (queued there by another grid of the target) keep it.
                experiments += experiment_names_of(session, existing["id"])
                delete_run(session, existing["id"])
            run_id = insert_run(session, run.columns)
            insert_run_rows(session, run_id, run.curves, run.evaluations, run.attempts)
            for artifact, _, destination in run.files:
                insert_artifact(
                    session, run_id, artifact | {"path": _relative(destination, artifact_root)}
                )
            add_to_experiments(session, run_id, experiments)
            report.merged.append(run.config_hash)
