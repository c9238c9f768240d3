"""The run queue: queuing grids, atomic claims, leases, retries.

A run moves queued -> running -> done, or back to queued after a failure or an expired
lease until `max_attempts` claims were used, then to failed. Every claim also opens a row
in `attempts`, closed in the same transaction as the run's change when the attempt ends,
with its outcome, time, env steps and the worker's provenance. A lease belongs to one
(worker id, attempt) pair and expires `lease_seconds` after the last heartbeat, measured
on the database's clock. Claiming reclaims expired leases and takes the oldest queued run
with the queued runs of its batch (`claim_batch`) in one transaction: `BEGIN IMMEDIATE`
on SQLite (one writer at a time), `FOR UPDATE SKIP LOCKED` on PostgreSQL (concurrent
claimers skip each other's rows).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sqlalchemy import ColumnElement, delete, func, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from tasrp.config import batch_key, config_from_json
from tasrp.platform.lease import Lease, assert_owner, lost, owned
from tasrp.store.clock import db_epoch
from tasrp.store.database import Database
from tasrp.store.schema import RUN_STATUSES, Attempt, Experiment, ExperimentRun, Run

if TYPE_CHECKING:
    from tasrp.platform.grid import Grid

DEFAULT_LEASE_SECONDS = 60.0
ERROR_TEXT_LIMIT = 20_000
_QUEUE_RETRIES = 3  # concurrent queuing of one grid on PostgreSQL can collide on the hash
_BATCH_CLAIM_LOCK = 0x7A5B  # the advisory lock key of batch claims on PostgreSQL


@dataclass(frozen=True)
class QueueReport:
    """What queuing a grid did."""

    experiment: str
    cells: int
    added: int  # new runs
    existing: int  # cells whose run was already in the database
    requeued: int  # failed runs put back (retry_failed)
    unlinked: int  # runs no longer in the spec, removed from this experiment (kept as runs)


def enqueue_grid(db: Database, grid: Grid, *, retry_failed: bool = False) -> QueueReport:
    """Create or update the experiment and queue every cell not yet in the database.

    The experiment's runs become exactly the spec's cells. Finished runs are never redone;
    with `retry_failed`, runs that failed are queued again with a fresh attempt budget.
    """
    for attempt in range(_QUEUE_RETRIES):
        try:
            with db.session() as session:
                return _enqueue(session, grid, retry_failed)
        except IntegrityError:
            if attempt == _QUEUE_RETRIES - 1:
                raise
    raise AssertionError("unreachable")


def _enqueue(session: Session, grid: Grid, retry_failed: bool) -> QueueReport:
    now = session.scalar(select(db_epoch()))
    experiment = session.scalar(select(Experiment).where(Experiment.name == grid.name))
    if experiment is None:
        experiment = Experiment(name=grid.name, created_at=now)
        session.add(experiment)
    experiment.description = grid.spec.description
    experiment.spec_path = grid.path
    experiment.spec_yaml = grid.source
    experiment.updated_at = now
    session.flush()

    by_hash = {cell.config.config_hash(): cell for cell in grid.cells}
    known = dict(
        session.execute(
            select(Run.config_hash, Run.id).where(Run.config_hash.in_(list(by_hash)))
        ).all()
    )
    new_runs = [
        Run(
            config_hash=config_hash,
            config_json=cell.config.canonical_json(),
            algorithm=cell.algorithm,
            scenario=cell.scenario,
            noise=cell.noise,
            seed=cell.seed,
            total_env_steps=cell.config.train.total_env_steps,
            max_attempts=grid.spec.max_attempts,
            created_at=now,
        )
        for config_hash, cell in by_hash.items()
        if config_hash not in known
    ]
    session.add_all(new_runs)
    session.flush()
    wanted = set(known.values()) | {run.id for run in new_runs}

    linked = set(
        session.scalars(
            select(ExperimentRun.run_id).where(ExperimentRun.experiment_id == experiment.id)
        )
    )
    stale = linked - wanted
    if stale:
        session.execute(
            delete(ExperimentRun).where(
                ExperimentRun.experiment_id == experiment.id, ExperimentRun.run_id.in_(stale)
            )
        )
    missing = sorted(wanted - linked)
    if missing:
        session.execute(
            insert(ExperimentRun), [{"experiment_id": experiment.id, "run_id": i} for i in missing]
        )
    requeued = 0
    if retry_failed:
        requeued = session.execute(
            update(Run)
            .where(Run.id.in_(wanted), Run.status == "failed")
            .values(status="queued", attempts=0, error=None, finished_at=None)
        ).rowcount
    return QueueReport(
        experiment=grid.name,
        cells=len(by_hash),
        added=len(new_runs),
        existing=len(known),
        requeued=requeued,
        unlinked=len(stale),
    )


def experiment_id(db: Database, name: str) -> int:
    """The id of experiment `name`; KeyError if there is none."""
    with db.session(write=False) as session:
        found = session.scalar(select(Experiment.id).where(Experiment.name == name))
    if found is None:
        raise KeyError(name)
    return found


# What a claim or a count covers: one experiment (its id), several (a run of any of them,
# once), or every run (None).
ExperimentScope = int | tuple[int, ...] | None


def _in_experiment(experiment: int | tuple[int, ...]) -> ColumnElement[bool]:
    """The run belongs to experiment `experiment` (its id), or to any of several."""
    ids = (experiment,) if isinstance(experiment, int) else experiment
    return Run.id.in_(select(ExperimentRun.run_id).where(ExperimentRun.experiment_id.in_(ids)))


def reclaim_expired(session: Session) -> int:
    """Requeue (or fail, once attempts are used up) every run whose lease has expired."""
    now = session.scalar(select(db_epoch()))
    expired = session.execute(
        select(Run.id, Run.worker_id, Run.attempts, Run.max_attempts)
        .where(Run.status == "running", Run.lease_expires_at < now)
        .with_for_update(skip_locked=True)
    ).all()
    for run_id, worker_id, attempts, max_attempts in expired:
        status = "failed" if attempts >= max_attempts else "queued"
        session.execute(
            update(Run)
            .where(Run.id == run_id, Run.status == "running", Run.attempts == attempts)
            .values(
                status=status,
                lease_expires_at=None,
                finished_at=now if status == "failed" else None,
                error=f"attempt {attempts}: lease of worker {worker_id} expired "
                "(no heartbeat: the worker died, hung or lost the database)",
            )
        )
        _close_attempt(session, run_id, "lost", now)  # its wall time died with the worker
    return len(expired)


def _open_attempt(run_id: int) -> ColumnElement[bool]:
    return (Attempt.run_id == run_id) & Attempt.ended_at.is_(None)


def _close_attempt(
    session: Session,
    run_id: int,
    outcome: str,
    now: Any,
    wall_time_s: float | None = None,
    sharing: int = 1,
) -> None:
    """End the run's open attempt row (if it has one: runs claimed before schema 0003 do
    not) with `outcome`, its time and the env steps the run stands at."""
    env_steps = select(Run.env_steps_done).where(Run.id == run_id).scalar_subquery()
    session.execute(
        update(Attempt)
        .where(_open_attempt(run_id))
        .values(
            outcome=outcome,
            ended_at=now,
            env_steps_end=env_steps,
            wall_time_s=wall_time_s,
            device_time_s=None if wall_time_s is None else wall_time_s / sharing,
        )
    )


@functools.lru_cache(maxsize=256)
def _stored_batch_key(config_json: str) -> str:
    return batch_key(config_from_json(config_json))


def same_batch(lead_json: str, config_json: str) -> bool:
    """Whether two stored configs train as one vmapped program (equal
    `tasrp.config.batch_key`). A config this code cannot rebuild matches nothing; as a lead
    it fails on its own."""
    try:
        return _stored_batch_key(lead_json) == _stored_batch_key(config_json)
    except Exception:
        return False


def claim_batch(
    db: Database,
    worker_id: str,
    size: int | Callable[[str], int],
    *,
    lease_seconds: float = DEFAULT_LEASE_SECONDS,
    experiment: ExperimentScope = None,
    run_id: int | None = None,
) -> list[Lease]:
    """Atomically take the oldest queued run (of `experiment`: one id or several, see
    ExperimentScope; or run `run_id` itself) and
    up to `size - 1` more queued runs of its batch (`same_batch` with it), oldest first: a
    run batch, the lead first; empty when nothing is claimable. A single run is
    `claim_batch(db, worker_id, 1)`.

    `size` may be a function of the lead's config_json (a size that depends on the lead's
    config, e.g. what fits the device); it must give at least 1.

    Expired leases are reclaimed first, in the same transaction. One transaction, so two
    workers that start together never split a batch between them: SQLite's
    `BEGIN IMMEDIATE` serialises it; on PostgreSQL, where row locks alone would let a
    second claimer take a lead's partner, batch claims also hold one transaction-level
    advisory lock.
    """
    if isinstance(size, int) and size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    with db.session() as session:
        if db.dialect == "postgresql" and not (isinstance(size, int) and size == 1):
            session.execute(select(func.pg_advisory_xact_lock(_BATCH_CLAIM_LOCK)))
        reclaim_expired(session)
        lead = _take(session, worker_id, lease_seconds, experiment, run_id)
        if lead is None:
            return []
        limit = size if isinstance(size, int) else size(lead.config_json)
        if limit < 1:
            raise ValueError(f"size must be >= 1, got {limit}")
        batch = [lead]
        for partner_id, config_json in _queued(session, experiment, like=lead.run_id):
            if len(batch) >= limit:
                break
            if not same_batch(lead.config_json, config_json):
                continue
            partner = _take(session, worker_id, lease_seconds, experiment, partner_id)
            if partner is not None:
                batch.append(partner)
        return batch


def _take(
    session: Session,
    worker_id: str,
    lease_seconds: float,
    experiment: ExperimentScope,
    run_id: int | None,
) -> Lease | None:
    """Claim the oldest queued run (of `experiment`, or `run_id`) in `session` and open its
    attempt row."""
    now = db_epoch()
    candidate = select(Run.id).where(Run.status == "queued")
    if experiment is not None:
        candidate = candidate.where(_in_experiment(experiment))
    if run_id is not None:
        candidate = candidate.where(Run.id == run_id)
    candidate = candidate.order_by(Run.id).limit(1).with_for_update(skip_locked=True)
    row = session.execute(
        update(Run)
        .where(Run.id == candidate.scalar_subquery(), Run.status == "queued")
        .values(
            status="running",
            worker_id=worker_id,
            attempts=Run.attempts + 1,
            heartbeat_at=now,
            lease_expires_at=now + lease_seconds,
            started_at=now,
            finished_at=None,
        )
        .returning(Run.id, Run.attempts, Run.config_hash, Run.config_json, Run.env_steps_done)
    ).first()
    if row is None:
        return None
    claims = select(func.coalesce(func.max(Attempt.number), 0) + 1).where(
        Attempt.run_id == row.id
    )
    session.execute(
        insert(Attempt).values(
            run_id=row.id,
            number=claims.scalar_subquery(),
            worker_id=worker_id,
            outcome="running",
            started_at=now,
            env_steps_start=row.env_steps_done,
        )
    )
    return Lease(
        run_id=row.id,
        worker_id=worker_id,
        attempt=row.attempts,
        config_hash=row.config_hash,
        config_json=row.config_json,
    )


def queued_runs(
    db: Database, *, experiment: ExperimentScope = None, like: int | None = None
) -> list[tuple[int, str]]:
    """(id, config_json) of the queued runs (of `experiment`), oldest first.

    With `like`, only those whose scenario and budget equal run `like`'s (two fields of the
    batch key that are columns): the candidates `claim_batch` offers `same_batch`.
    """
    with db.session(write=False) as session:
        return _queued(session, experiment, like)


def _queued(
    session: Session, experiment: ExperimentScope, like: int | None
) -> list[tuple[int, str]]:
    query = select(Run.id, Run.config_json).where(Run.status == "queued")
    if experiment is not None:
        query = query.where(_in_experiment(experiment))
    if like is not None:
        lead = session.execute(
            select(Run.scenario, Run.total_env_steps).where(Run.id == like)
        ).one_or_none()
        if lead is None:
            return []
        query = query.where(
            Run.id != like,
            Run.scenario == lead.scenario,
            Run.total_env_steps == lead.total_env_steps,
        )
    return [(row.id, row.config_json) for row in session.execute(query.order_by(Run.id))]


def _update_owned(
    db: Database,
    lease: Lease,
    then: Callable[[Session], object] | None = None,
    **values: object,
) -> None:
    """Update the run row if the lease is still ours (else LeaseLost) and then, in the same
    transaction, `then(session)` (the attempt row's share of the change)."""
    with db.session() as session:
        done = session.execute(update(Run).where(owned(lease)).values(**values)).rowcount
        if done == 1 and then is not None:
            then(session)
    if done != 1:
        raise lost(lease)


def _ending(
    lease: Lease, outcome: str, wall_time_s: float, sharing: int
) -> Callable[[Session], None]:
    def close(session: Session) -> None:
        _close_attempt(session, lease.run_id, outcome, db_epoch(), wall_time_s, sharing)

    return close


def heartbeat(db: Database, lease: Lease, lease_seconds: float = DEFAULT_LEASE_SECONDS) -> None:
    """Extend the lease to `lease_seconds` from now (database clock); raises LeaseLost."""
    now = db_epoch()
    _update_owned(db, lease, heartbeat_at=now, lease_expires_at=now + lease_seconds)


def report_progress(
    db: Database,
    lease: Lease,
    env_step: int,
    total_env_steps: int,
    steps_per_second: float,
    lease_seconds: float = DEFAULT_LEASE_SECONDS,
) -> None:
    """Store progress and renew the lease in one statement; raises LeaseLost."""
    now = db_epoch()
    _update_owned(
        db,
        lease,
        env_steps_done=int(env_step),
        total_env_steps=int(total_env_steps),
        steps_per_second=float(steps_per_second),
        progress_at=now,
        heartbeat_at=now,
        lease_expires_at=now + lease_seconds,
    )


def _time_spent(wall_time_s: float, sharing: int) -> dict[str, Any]:
    """The attempt's additions to the run's wall time and device time (the wall time over
    the `sharing` runs that had the device: run-batch members x workers on the device).
    A device time already unknown (NULL) stays unknown."""
    if sharing < 1:
        raise ValueError(f"runs sharing the device must be >= 1, got {sharing}")
    return {
        "wall_time_s": Run.wall_time_s + wall_time_s,
        "device_time_s": Run.device_time_s + wall_time_s / sharing,
    }


def complete_run(db: Database, lease: Lease, wall_time_s: float, sharing: int = 1) -> None:
    """Mark the run done (its results are complete); raises LeaseLost. `sharing`: the runs
    that shared the device during the attempt (see `_time_spent`)."""
    _update_owned(
        db,
        lease,
        _ending(lease, "done", wall_time_s, sharing),
        status="done",
        finished_at=db_epoch(),
        lease_expires_at=None,
        error=None,
        **_time_spent(wall_time_s, sharing),
    )


def fail_run(
    db: Database,
    lease: Lease,
    error: str,
    wall_time_s: float,
    *,
    permanent: bool = False,
    sharing: int = 1,
) -> str:
    """Record a failed attempt: queued again while attempts remain, else failed.

    `permanent` fails at once (an error no retry can fix). Returns the new status.
    """
    with db.session() as session:
        assert_owner(session, lease)
        max_attempts = session.scalar(select(Run.max_attempts).where(Run.id == lease.run_id))
        status = "failed" if permanent or lease.attempt >= max_attempts else "queued"
        session.execute(
            update(Run)
            .where(owned(lease))
            .values(
                status=status,
                error=f"attempt {lease.attempt}: {db.redact(error)}"[-ERROR_TEXT_LIMIT:],
                lease_expires_at=None,
                finished_at=db_epoch() if status == "failed" else None,
                **_time_spent(wall_time_s, sharing),
            )
        )
        outcome = "failed" if status == "failed" else "retry"
        _close_attempt(session, lease.run_id, outcome, db_epoch(), wall_time_s, sharing)
    return status


def release_run(db: Database, lease: Lease, wall_time_s: float, sharing: int = 1) -> None:
    """Give a run back untouched (the worker was asked to stop): the attempt is not counted."""
    _update_owned(
        db,
        lease,
        _ending(lease, "released", wall_time_s, sharing),
        status="queued",
        attempts=Run.attempts - 1,
        lease_expires_at=None,
        **_time_spent(wall_time_s, sharing),
    )


def status_counts(db: Database, experiment: ExperimentScope = None) -> dict[str, int]:
    """Number of runs per status (every status present, zero where none)."""
    query = select(Run.status, func.count()).group_by(Run.status)
    if experiment is not None:
        query = query.where(_in_experiment(experiment))
    with db.session(write=False) as session:
        counts = dict(session.execute(query).all())
    return {status: counts.get(status, 0) for status in RUN_STATUSES}


ATTEMPT_PROVENANCE = ("git_commit", "git_dirty", "python_version", "device_kind", "device_name")


def record_provenance(db: Database, lease: Lease, columns: dict[str, object]) -> None:
    """Store the attempt's reproducibility record (tasrp.platform.provenance) on the run row, and
    its commit, Python and device (`ATTEMPT_PROVENANCE`) on the open attempt row."""
    on_attempt = {k: columns[k] for k in ATTEMPT_PROVENANCE if k in columns}
    _update_owned(
        db,
        lease,
        lambda session: session.execute(
            update(Attempt).where(_open_attempt(lease.run_id)).values(on_attempt)
        ),
        **columns,
    )
