"""A worker: claim a run batch, execute it through `tasrp.training.job.execute_batch`, record
each member's outcome.

The worker claims, in one transaction (`tasrp.platform.queue.claim_batch`), the oldest
queued run and up to `batch - 1` queued runs of its batch (equal `tasrp.config.batch_key`:
configs that differ only in the fields the compiled program traces) and trains them as one
vmapped program; a single run is a batch of one. Every member keeps its own lease,
checkpoint directory, results and outcome (docs/platform.md, "Run batches").

While a job runs, a background thread renews each member's lease every `lease_seconds / 4`;
if the process dies the heartbeats stop, the lease expires on the database's clock and
another worker resumes the run from its checkpoint directory (`<checkpoints>/<config hash>`).
A member whose job returned has finished: the worker checks that every evaluation round of
its protocol is stored before it marks the run done.

The worker's log gets a progress line of each run it holds at each change of its phase
(compiling when its attempt starts, evaluating scenario k of n as each scenario starts,
done or failed at its outcome) and while it trains at `tasrp run`'s cadence: the lines
`tasrp run` prints (`tasrp.platform.progress.run_line`, docs/platform.md "Progress").
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tasrp.config import RunConfig, config_from_json, is_config_hash
from tasrp.contract import EvaluationRow, JobStopped, LeaseLost
from tasrp.platform import provenance
from tasrp.platform.lease import Lease
from tasrp.platform.progress import ProgressCadence, RunProgress, read_run
from tasrp.platform.queue import (
    DEFAULT_LEASE_SECONDS,
    ExperimentScope,
    claim_batch,
    complete_run,
    experiment_id,
    fail_run,
    heartbeat,
    queued_runs,
    record_provenance,
    release_run,
    report_progress,
    status_counts,
)
from tasrp.platform.results import (
    missing_evaluations,
    write_artifact,
    write_curves,
    write_evaluations,
)
from tasrp.store.database import Database, open_database

log = logging.getLogger("tasrp.platform.worker")

# A run batch's configs and contexts -> per member None (complete) or what ended it;
# called with `on_outcome=` (index, outcome), which it may call once per member as soon as
# that member's outcome is final (see tasrp.training.job.execute_batch).
ExecuteBatch = Callable[..., list[BaseException | None]]
OnOutcome = Callable[[int, BaseException | None], None]
DEFAULT_CHECKPOINTS = "checkpoints"
AUTO_BATCH = "auto"
DEVICE_GROUP_LIMIT = 200  # the length of `attempts.device_group`


def load_execute_batch() -> ExecuteBatch:
    """`tasrp.training.job.execute_batch`, imported lazily (it pulls in jax and the training
    core)."""
    from tasrp.training.job import execute_batch

    return execute_batch


def default_worker_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}"


class LeaseKeeper:
    """Renews a lease from a daemon thread until stopped; remembers if the lease was lost."""

    def __init__(self, db: Database, lease: Lease, lease_seconds: float) -> None:
        self.db, self.lease, self.lease_seconds = db, lease, lease_seconds
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="tasrp-heartbeat", daemon=True)

    def __enter__(self) -> LeaseKeeper:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _beat(self) -> None:
        while not self._stop.wait(self.lease_seconds / 4):
            try:
                heartbeat(self.db, self.lease, self.lease_seconds)
            except LeaseLost:
                log.warning("run %d: lease lost", self.lease.run_id)
                self.lost.set()
                return
            except Exception:  # a database hiccup: the next beat may succeed
                log.exception("run %d: heartbeat failed", self.lease.run_id)


@dataclass
class DatabaseJobContext:
    """The JobContext (tasrp.contract) a worker gives each member of `execute_batch`; writes
    go to the database."""

    db: Database
    lease: Lease
    checkpoint_dir: Path
    lease_seconds: float
    stop_requested: threading.Event
    lease_lost: threading.Event
    # When the worker log gets a progress line (the lines `tasrp run` prints).
    log_cadence: ProgressCadence = field(default_factory=ProgressCadence)
    # The run as last read or reported (None until read): what its next line starts from.
    shown: RunProgress | None = None

    def _check(self) -> None:
        if self.lease_lost.is_set():
            raise LeaseLost(f"run {self.lease.run_id}: lease lost")

    def heartbeat(self) -> None:
        self._check()
        try:
            heartbeat(self.db, self.lease, self.lease_seconds)
        except LeaseLost:
            self.lease_lost.set()
            raise

    def report_progress(self, env_step: int, total_env_steps: int, steps_per_second: float) -> None:
        self._check()
        try:
            report_progress(
                self.db, self.lease, env_step, total_env_steps, steps_per_second, self.lease_seconds
            )
        except LeaseLost:
            self.lease_lost.set()
            raise
        if self.shown is None:
            self.log_progress()
        else:  # what the write changed, without reading the run back after every chunk
            self._log(dataclasses.replace(
                self.shown, env_steps_done=env_step, steps_per_second=steps_per_second
            ))

    def log_progress(self) -> None:
        """Log the run's progress line as `tasrp status` reads it now, when one is due
        (`log_cadence`); a failed read only skips the line."""
        try:
            run = read_run(self.db, self.lease.run_id)
        except Exception as err:  # a database hiccup must not end the job
            log.warning("run %d: no progress line (%s)", self.lease.run_id, err)
            return
        self._log(run)

    def _log(self, run: RunProgress) -> None:
        self.shown = run
        line = self.log_cadence.run_line(run)
        if line is not None:
            log.info(line)

    def write_curves(self, rows: list[tuple[int, str, float]]) -> None:
        self._check()
        write_curves(self.db, self.lease, rows)

    def write_evaluations(self, rows: list[EvaluationRow]) -> None:
        self._check()
        write_evaluations(self.db, self.lease, rows)
        self.log_progress()  # the next scenario starts: the job writes one at a time

    def write_artifact(self, kind: str, path: Path) -> None:
        self._check()
        write_artifact(self.db, self.lease, kind, path)

    def should_stop(self) -> bool:
        return self.stop_requested.is_set() or self.lease_lost.is_set()


@dataclass
class WorkerOptions:
    """How a worker runs. `experiments` (names; none: every experiment) / `run_id`
    restrict what it claims."""

    db: str
    worker_id: str = field(default_factory=default_worker_id)
    checkpoints: Path = Path(DEFAULT_CHECKPOINTS)
    lease_seconds: float = DEFAULT_LEASE_SECONDS
    experiments: tuple[str, ...] = ()
    run_id: int | None = None
    max_runs: int | None = None
    wait: bool = False  # keep polling for new work when the queue is empty
    poll_seconds: float = 5.0
    capture_device: bool = True  # record jax's device (imports jax)
    # Runs trained together as one vmapped program: a claimed run and up to batch - 1 queued
    # runs of its batch key; AUTO_BATCH: as many as the device holds
    # (tasrp.platform.batch_size.auto_batch_size). 1: one run at a time. Not with run_id.
    batch: int | str = 1
    # The device this worker shares with others (`tasrp run` names one per GPU it pins
    # workers to): stored on its attempts, whose device time is their wall time shared
    # among the group's attempts open at each instant (tasrp.platform.queue._device_time).
    # None: the worker has its device to itself (shared only among its batch's members).
    device_group: str | None = None


@dataclass
class WorkerSummary:
    """Run ids per outcome of one worker's session."""

    done: list[int] = field(default_factory=list)
    retried: list[int] = field(default_factory=list)  # failed, queued again
    failed: list[int] = field(default_factory=list)  # failed for good
    released: list[int] = field(default_factory=list)  # stopped on request
    lost: list[int] = field(default_factory=list)  # lease taken away

    def record(self, outcome: str, run_id: int) -> None:
        getattr(self, outcome).append(run_id)

    @property
    def handled(self) -> int:
        return sum(len(v) for v in (self.done, self.retried, self.failed, self.released, self.lost))


def check_device_group(group: str | None) -> None:
    """ValueError unless `group` is None or a device group's name: 1 to
    DEVICE_GROUP_LIMIT printable characters, not all blank."""
    if group is None:
        return
    if not group.strip() or len(group) > DEVICE_GROUP_LIMIT or not group.isprintable():
        raise ValueError(
            f"a device group is 1 to {DEVICE_GROUP_LIMIT} printable characters, not all "
            f"blank; got {group[:80]!r}"
        )


def _rebuild_config(db: Database, lease: Lease) -> RunConfig | None:
    """The lease's config, or None after failing the run for good (no retry can help)."""
    try:
        return config_from_json(lease.config_json)
    except Exception as err:  # a config this code cannot rebuild
        fail_run(db, lease, f"cannot rebuild the run config: {err}", 0.0, permanent=True)
        return None


def execute_claimed_batch(
    db: Database,
    leases: list[Lease],
    execute_batch: ExecuteBatch,
    options: WorkerOptions,
    stop_requested: threading.Event,
) -> list[tuple[Lease, str]]:
    """Run a batch claimed by `claim_batch` (the lead first) as one `execute_batch` call and
    return each member's lease and outcome (done, retried, failed, released or lost).

    Each member gets its config (one this code cannot rebuild fails for good, alone), its
    provenance, checkpoint directory, heartbeat thread and job context; its outcome is
    recorded by `_record_outcome` as soon as `execute_batch` reports it through `on_outcome`
    (a partner given back before training, a member evaluated while others still are), else
    when it returns. The wall time of each is the batch's (from the start of this call); its
    device time its share of that (tasrp.platform.queue._device_time: among the members
    and the attempts of `options.device_group`'s other workers open meanwhile).
    """
    started = time.monotonic()
    for lease in leases:
        log.info("run %d attempt %d: started", lease.run_id, lease.attempt)
    if len(leases) > 1:
        log.info("batch of runs %s", [lease.run_id for lease in leases])
    outcomes: dict[int, str] = {}
    columns = provenance.capture(options.capture_device).as_columns()
    with contextlib.ExitStack() as stack:
        live: list[tuple[int, Lease, RunConfig, DatabaseJobContext, LeaseKeeper]] = []

        def record(position: int, error: BaseException | None) -> None:
            index, lease, config, context, keeper = live[position]
            if index not in outcomes:
                error = _as_stop(error, stop_requested)
                keeper.__exit__()  # the outcome ends the lease: stop renewing it first
                outcomes[index] = _record_outcome(db, lease, config, error, started)
                if outcomes[index] != "lost":  # a lost run is its new owner's to show
                    context.log_progress()

        def record_now(position: int, error: BaseException | None) -> None:
            try:
                record(position, error)
            except Exception:  # e.g. a database hiccup: recorded again when the batch ends
                log.exception("run %d: recording its outcome failed", live[position][1].run_id)

        for index, lease in enumerate(leases):
            config = _rebuild_config(db, lease)
            if config is None:
                outcomes[index] = "failed"
                continue
            try:
                record_provenance(db, lease, columns)
            except LeaseLost:
                outcomes[index] = "lost"
                continue
            if not is_config_hash(lease.config_hash):  # it names a folder: no '..', no '/'
                shown = str(lease.config_hash)[:80]
                error = f"config_hash {shown!r} is not 64 lowercase hex digits"
                fail_run(db, lease, error, 0.0, permanent=True)
                outcomes[index] = "failed"
                continue
            checkpoint_dir = Path(options.checkpoints) / lease.config_hash
            checkpoint_dir.mkdir(parents=True, exist_ok=True)
            keeper = stack.enter_context(LeaseKeeper(db, lease, options.lease_seconds))
            context = DatabaseJobContext(
                db, lease, checkpoint_dir, options.lease_seconds, stop_requested, keeper.lost
            )
            context.log_progress()
            live.append((index, lease, config, context, keeper))
        if live:
            configs, contexts = [m[2] for m in live], [m[3] for m in live]
            errors = _execute(execute_batch, configs, contexts, record_now)
            for position, error in enumerate(errors):
                record(position, error)
    return [(lease, outcomes[index]) for index, lease in enumerate(leases)]


def _as_stop(error: BaseException | None, stop_requested: threading.Event) -> BaseException | None:
    """An error raised once a stop was requested, taken as the stop (JobStopped): the signal
    that asks for it reaches the worker's process group, so a compiler it waits on (XLA's
    `ptxas`) dies with it. The run then goes back to the queue without spending an attempt;
    a genuine error comes back in the next one."""
    if error is None or isinstance(error, JobStopped | LeaseLost) or not stop_requested.is_set():
        return error
    first_line = (str(error).splitlines() or [""])[0][:200]
    log.warning("%s once the stop was requested, taken as the stop: %s",
                type(error).__name__, first_line)
    return JobStopped(f"stopped: {type(error).__name__} once the stop was requested")


def _execute(
    execute_batch: ExecuteBatch,
    configs: list[RunConfig],
    contexts: list[DatabaseJobContext],
    on_outcome: OnOutcome,
) -> list[BaseException | None]:
    """`execute_batch`'s outcomes; what it raises (or a wrong count) ends every member
    whose outcome it has not reported yet."""
    try:
        errors = list(execute_batch(configs, contexts, on_outcome=on_outcome))
        if len(errors) != len(configs):
            raise RuntimeError(f"execute_batch returned {len(errors)} outcomes for {len(configs)}")
    except Exception as err:
        return [err] * len(configs)
    return errors


def _record_outcome(
    db: Database,
    lease: Lease,
    config: RunConfig,
    error: BaseException | None,
    started: float,
) -> str:
    """Record how the attempt ended (`error`: None when the job returned): released
    (JobStopped), lost (LeaseLost), retried or failed (any other error, or evaluation rounds
    missing after a return; the traceback or the rounds stored), else done."""
    try:
        if isinstance(error, JobStopped):
            release_run(db, lease, time.monotonic() - started)
            return "released"
        if isinstance(error, LeaseLost):
            return "lost"
        if error is not None:
            message = "".join(traceback.format_exception(error))
            status = fail_run(db, lease, message, time.monotonic() - started)
            return "failed" if status == "failed" else "retried"
        missing = missing_evaluations(db, lease.run_id, config)
        if missing:
            shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
            message = f"the job returned without {len(missing)} evaluation round(s): {shown}"
            status = fail_run(db, lease, message, time.monotonic() - started)
            return "failed" if status == "failed" else "retried"
        complete_run(db, lease, time.monotonic() - started)
        return "done"
    except LeaseLost:
        return "lost"


def _has_pending(db: Database, experiment: ExperimentScope) -> bool:
    counts = status_counts(db, experiment)
    return counts["queued"] + counts["running"] > 0


def _stored_config(config_json: str) -> RunConfig | None:
    """A queued run's config, or None when this code cannot rebuild it (its claim then
    fails it for good: `_rebuild_config`)."""
    try:
        return config_from_json(config_json)
    except Exception:
        return None


def batch_limit(options: WorkerOptions) -> int | Callable[[str], int]:
    """The `size` the worker's claims pass to `claim_batch`: `options.batch` (1 with
    `run_id`), or with AUTO_BATCH the function of the lead's config that
    `tasrp.platform.batch_size.auto_batch_size` gives on this process's device."""
    if options.run_id is not None:
        return 1
    if options.batch == AUTO_BATCH:
        from tasrp.platform.batch_size import auto_batch_size

        def auto(config_json: str) -> int:
            config = _stored_config(config_json)
            return 1 if config is None else auto_batch_size(config)

        return auto
    if isinstance(options.batch, bool) or not isinstance(options.batch, int) or options.batch < 1:
        raise ValueError(f"batch must be an integer >= 1 or {AUTO_BATCH!r}, got {options.batch!r}")
    return options.batch


def run_worker(
    options: WorkerOptions,
    execute_batch: ExecuteBatch | None = None,
    stop_requested: threading.Event | None = None,
) -> WorkerSummary:
    """Claim and execute run batches until none is left (or `max_runs`, or a stop request).

    Without `wait`, the worker leaves once nothing is queued or running; while another
    worker's run is running it keeps polling, so a run whose lease expires is picked up.
    Each claim takes a batch of up to `options.batch` runs (never more than `max_runs`
    leaves) and runs it through `execute_batch` (default `tasrp.training.job.execute_batch`).
    """
    limit = batch_limit(options)
    check_device_group(options.device_group)
    execute_batch = execute_batch or load_execute_batch()
    stop_requested = stop_requested or threading.Event()
    summary = WorkerSummary()
    db = open_database(options.db, must_exist=True)
    try:
        scope = tuple(experiment_id(db, name) for name in options.experiments) or None
        if isinstance(limit, int) and limit > 1:
            from tasrp.platform.batch_size import check_batch_fits

            # Refused before anything is claimed (BatchTooLargeError), by the oldest run's key.
            for _, config_json in queued_runs(db, experiment=scope)[:1]:
                config = _stored_config(config_json)
                if config is not None:
                    check_batch_fits(config, limit)
        while not stop_requested.is_set():
            if options.max_runs is not None and summary.handled >= options.max_runs:
                break
            size = limit
            if options.max_runs is not None:
                left = options.max_runs - summary.handled
                size = _at_most(limit, left)
            if callable(size):
                # The estimate builds the lead's Trainer: before the claim's transaction.
                oldest = queued_runs(db, experiment=scope)[:1]
                for _, config_json in oldest:
                    size(config_json)
            leases = claim_batch(
                db,
                options.worker_id,
                size,
                lease_seconds=options.lease_seconds,
                experiment=scope,
                run_id=options.run_id,
                device_group=options.device_group,
            )
            if not leases:
                if options.run_id is not None or not (options.wait or _has_pending(db, scope)):
                    break
                stop_requested.wait(options.poll_seconds)
                continue
            outcomes = execute_claimed_batch(db, leases, execute_batch, options, stop_requested)
            for claimed, outcome in outcomes:
                log.info("run %d attempt %d: %s", claimed.run_id, claimed.attempt, outcome)
                summary.record(outcome, claimed.run_id)
    finally:
        db.close()
    return summary


def _at_most(limit: int | Callable[[str], int], most: int) -> int | Callable[[str], int]:
    """`limit` capped at `most` runs."""
    if isinstance(limit, int):
        return min(limit, most)
    return lambda config_json: min(limit(config_json), most)


def install_stop_signals(stop_requested: threading.Event) -> None:
    """SIGTERM and the first SIGINT ask the worker to stop after checkpointing."""

    def _request_stop(signum: int, _frame: object) -> None:
        log.warning("signal %d: stopping after the current checkpoint", signum)
        stop_requested.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C interrupts

    signal.signal(signal.SIGTERM, _request_stop)
    signal.signal(signal.SIGINT, _request_stop)
