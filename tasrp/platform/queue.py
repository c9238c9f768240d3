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
    device_time_s: float | None = None,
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
            device_time_s=device_time_s,
        )
    )


def device_share(start: float, end: float, others: list[tuple[float, float | None]]) -> float:
    """The attempt's mean share of its device over [start, end]:

        share = 1 / (end - start) * integral from start to end of dt / n(t)

    where n(t) is 1 (the attempt itself) plus the `others` (started_at, ended_at) open at t
    (started_at <= t < ended_at; one without an end is open until `end`). Where the
    interval is empty, 1 / n(end).
    """
    if end <= start:
        return 1.0 / (1 + sum(1 for a, b in others if a <= end and (b is None or b > end)))
    clipped = [(max(a, start), end if b is None else min(b, end)) for a, b in others]
    clipped = [(a, b) for a, b in clipped if a < b]
    events = sorted([(a, 1) for a, _ in clipped] + [(b, -1) for _, b in clipped])
    total, open_now, at = 0.0, 1, start
    for when, change in events:
        total += (when - at) / open_now
        open_now, at = open_now + change, when
    total += (end - at) / open_now
    return total / (end - start)


def _device_time(session: Session, run_id: int, now: float, wall_time_s: float) -> float:
    """The device time of the run's open attempt, ending at `now`: its wall time times its
    mean share of the device (`device_share`).

    The attempts that share it are those of its `device_group` (the workers one GPU holds:
    `tasrp run` gives its workers one group per GPU, `tasrp worker --device-group` by hand);
    an attempt without a group shares only with its own worker's (its run batch's other
    members). Each attempt open at an instant gets an equal part of it, so over every
    attempt of a group the device times add up to the time anything of it was open, and a
    worker whose siblings hold nothing has the device alone. A run batch's K members are K
    attempts open together: while the batch runs alone each gets 1 / K. The intervals are
    the attempts' `started_at` and `ended_at` (an open attempt's end is `now`) on the
    database's clock; the wall time is the worker's. An attempt without a row (claimed
    before schema 0003) has the device alone."""
    mine = session.execute(
        select(Attempt.id, Attempt.started_at, Attempt.worker_id, Attempt.device_group)
        .where(_open_attempt(run_id))
        .order_by(Attempt.number.desc())
        .limit(1)
    ).first()
    if mine is None:
        return wall_time_s
    if mine.device_group is None:
        group = Attempt.device_group.is_(None) & (Attempt.worker_id == mine.worker_id)
    else:
        group = Attempt.device_group == mine.device_group
    others = session.execute(
        select(Attempt.started_at, Attempt.ended_at).where(
            group,
            Attempt.id != mine.id,
            Attempt.started_at < now,
            Attempt.ended_at.is_(None) | (Attempt.ended_at > mine.started_at),
        )
    ).all()
    return wall_time_s * device_share(mine.started_at, now, [tuple(row) for row in others])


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
    device_group: str | None = None,
) -> list[Lease]:
    """Atomically take the oldest queued run (of `experiment`: one id or several, see
    ExperimentScope; or run `run_id` itself) and
    up to `size - 1` more queued runs of its batch (`same_batch` with it), oldest first: a
    run batch, the lead first; empty when nothing is claimable. A single run is
    `claim_batch(db, worker_id, 1)`.

    `size` may be a function of the lead's config_json (a size that depends on the lead's
    config, e.g. what fits the device); it must give at least 1. `device_group` goes on the
    attempt rows: the device the worker shares with others (`_device_time`).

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
        lead = _take(session, worker_id, lease_seconds, experiment, run_id, device_group)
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
            partner = _take(
                session, worker_id, lease_seconds, experiment, partner_id, device_group
            )
            if partner is not None:
                batch.append(partner)
        return batch


def _take(
    session: Session,
    worker_id: str,
    lease_seconds: float,
    experiment: ExperimentScope,
    run_id: int | None,
    device_group: str | None = None,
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
            device_group=device_group,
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


def _end_attempt(
    session: Session, lease: Lease, outcome: str, wall_time_s: float, **values: object
) -> None:
    """In `session`: check the lease (LeaseLost), then update the run with `values` and the
    attempt's wall and device time (`_device_time`), and close its attempt row."""
    if wall_time_s < 0:
        raise ValueError(f"wall time must be >= 0, got {wall_time_s}")
    assert_owner(session, lease)
    now = session.scalar(select(db_epoch()))
    device_time_s = _device_time(session, lease.run_id, now, wall_time_s)
    session.execute(
        update(Run)
        .where(owned(lease))
        .values(
            **values,
            wall_time_s=Run.wall_time_s + wall_time_s,
            device_time_s=Run.device_time_s + device_time_s,  # NULL (unknown) stays NULL
        )
    )
    _close_attempt(session, lease.run_id, outcome, now, wall_time_s, device_time_s)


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


def complete_run(db: Database, lease: Lease, wall_time_s: float) -> None:
    """Mark the run done (its results are complete); raises LeaseLost. The attempt's wall
    time is added to the run's, its share of the device to its device time
    (`_device_time`)."""
    with db.session() as session:
        _end_attempt(
            session, lease, "done", wall_time_s,
            status="done", finished_at=db_epoch(), lease_expires_at=None, error=None,
        )


def fail_run(
    db: Database,
    lease: Lease,
    error: str,
    wall_time_s: float,
    *,
    permanent: bool = False,
) -> str:
    """Record a failed attempt: queued again while attempts remain, else failed.

    `permanent` fails at once (an error no retry can fix). Returns the new status.
    """
    with db.session() as session:
        assert_owner(session, lease)  # locks the run row before reading it
        max_attempts = session.scalar(select(Run.max_attempts).where(Run.id == lease.run_id))
        status = "failed" if permanent or lease.attempt >= max_attempts else "queued"
        _end_attempt(
            session, lease, "failed" if status == "failed" else "retry", wall_time_s,
            status=status,
            error=f"attempt {lease.attempt}: {db.redact(error)}"[-ERROR_TEXT_LIMIT:],
            lease_expires_at=None,
            finished_at=db_epoch() if status == "failed" else None,
        )
    return status


def release_run(db: Database, lease: Lease, wall_time_s: float) -> None:
    """Give a run back untouched (the worker was asked to stop): the attempt is not counted."""
    with db.session() as session:
        _end_attempt(
            session, lease, "released", wall_time_s,
            status="queued", attempts=Run.attempts - 1, lease_expires_at=None,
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
