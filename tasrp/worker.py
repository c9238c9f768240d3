"""A worker: claim a run, execute it through `tasrp.job.execute_run`, record the outcome.

While a job runs, a background thread renews the lease every `lease_seconds / 4`; if the
process dies the heartbeats stop, the lease expires on the database's clock and another
worker resumes the run from its checkpoint directory (`<checkpoints>/<config hash>`).
A job that returns has finished: the worker checks that every evaluation round of the
protocol is stored before it marks the run done.
"""

from __future__ import annotations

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

from tasrp import provenance
from tasrp.config import RunConfig
from tasrp.grid import config_from_json
from tasrp.jobs import EvaluationRow, JobStopped, LeaseLost
from tasrp.queue import (
    DEFAULT_LEASE_SECONDS,
    Lease,
    claim_run,
    complete_run,
    experiment_id,
    fail_run,
    heartbeat,
    record_provenance,
    release_run,
    report_progress,
    status_counts,
)
from tasrp.results import missing_evaluations, write_artifact, write_curves, write_evaluations
from tasrp.store.database import Database, open_database

log = logging.getLogger("tasrp.worker")

ExecuteRun = Callable[[RunConfig, "DatabaseJobContext"], None]
DEFAULT_CHECKPOINTS = "checkpoints"


class JobUnavailableError(RuntimeError):
    """`tasrp.job.execute_run` cannot be imported."""


def load_execute_run() -> ExecuteRun:
    """Import the job entry point lazily (it pulls in jax and the training core)."""
    try:
        from tasrp.job import execute_run
    except ModuleNotFoundError as err:
        if err.name != "tasrp.job":
            raise
        raise JobUnavailableError("tasrp.job.execute_run is not in this checkout yet") from None
    return execute_run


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
    """The JobContext (tasrp.jobs) a worker hands to `execute_run`; writes go to the database."""

    db: Database
    lease: Lease
    checkpoint_dir: Path
    lease_seconds: float
    stop_requested: threading.Event
    lease_lost: threading.Event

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

    def write_curves(self, rows: list[tuple[int, str, float]]) -> None:
        self._check()
        write_curves(self.db, self.lease, rows)

    def write_evaluations(self, rows: list[EvaluationRow]) -> None:
        self._check()
        write_evaluations(self.db, self.lease, rows)

    def write_artifact(self, kind: str, path: Path) -> None:
        self._check()
        write_artifact(self.db, self.lease, kind, path)

    def should_stop(self) -> bool:
        return self.stop_requested.is_set() or self.lease_lost.is_set()


@dataclass
class WorkerOptions:
    """How a worker runs. `experiment` / `run_id` restrict what it claims."""

    db: str
    worker_id: str = field(default_factory=default_worker_id)
    checkpoints: Path = Path(DEFAULT_CHECKPOINTS)
    lease_seconds: float = DEFAULT_LEASE_SECONDS
    experiment: str | None = None
    run_id: int | None = None
    max_runs: int | None = None
    wait: bool = False  # keep polling for new work when the queue is empty
    poll_seconds: float = 5.0
    capture_device: bool = True  # record jax's device (imports jax)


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


def execute_claimed(
    db: Database,
    lease: Lease,
    execute: ExecuteRun,
    options: WorkerOptions,
    stop_requested: threading.Event,
) -> str:
    """Run one claimed run to an outcome: done, retried, failed, released or lost."""
    started = time.monotonic()
    try:
        config = config_from_json(lease.config_json)
    except Exception as err:  # a config this code cannot rebuild: no retry can help
        fail_run(db, lease, f"cannot rebuild the run config: {err}", 0.0, permanent=True)
        return "failed"
    try:
        record_provenance(db, lease, provenance.capture(options.capture_device).as_columns())
        checkpoint_dir = Path(options.checkpoints) / lease.config_hash
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
        with LeaseKeeper(db, lease, options.lease_seconds) as keeper:
            context = DatabaseJobContext(
                db, lease, checkpoint_dir, options.lease_seconds, stop_requested, keeper.lost
            )
            return _finish(db, lease, config, execute, context, started)
    except LeaseLost:
        return "lost"


def _finish(
    db: Database,
    lease: Lease,
    config: RunConfig,
    execute: ExecuteRun,
    context: DatabaseJobContext,
    started: float,
) -> str:
    try:
        execute(config, context)
    except JobStopped:
        release_run(db, lease, time.monotonic() - started)
        return "released"
    except LeaseLost:
        return "lost"
    except Exception:
        status = fail_run(db, lease, traceback.format_exc(), time.monotonic() - started)
        return "failed" if status == "failed" else "retried"
    missing = missing_evaluations(db, lease.run_id, config)
    if missing:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        message = f"the job returned without {len(missing)} evaluation round(s): {shown}"
        status = fail_run(db, lease, message, time.monotonic() - started)
        return "failed" if status == "failed" else "retried"
    complete_run(db, lease, time.monotonic() - started)
    return "done"


def _has_pending(db: Database, experiment: int | None) -> bool:
    counts = status_counts(db, experiment)
    return counts["queued"] + counts["running"] > 0


def run_worker(
    options: WorkerOptions,
    execute: ExecuteRun | None = None,
    stop_requested: threading.Event | None = None,
) -> WorkerSummary:
    """Claim and execute runs until none is left (or `max_runs`, or a stop request).

    Without `wait`, the worker leaves once nothing is queued or running; while another
    worker's run is running it keeps polling, so a run whose lease expires is picked up.
    """
    execute = execute or load_execute_run()
    stop_requested = stop_requested or threading.Event()
    summary = WorkerSummary()
    db = open_database(options.db, must_exist=True)
    try:
        scope = experiment_id(db, options.experiment) if options.experiment else None
        while not stop_requested.is_set():
            if options.max_runs is not None and summary.handled >= options.max_runs:
                break
            lease = claim_run(
                db,
                options.worker_id,
                lease_seconds=options.lease_seconds,
                experiment=scope,
                run_id=options.run_id,
            )
            if lease is None:
                if options.run_id is not None or not (options.wait or _has_pending(db, scope)):
                    break
                stop_requested.wait(options.poll_seconds)
                continue
            log.info("run %d attempt %d: started", lease.run_id, lease.attempt)
            outcome = execute_claimed(db, lease, execute, options, stop_requested)
            log.info("run %d attempt %d: %s", lease.run_id, lease.attempt, outcome)
            summary.record(outcome, lease.run_id)
    finally:
        db.close()
    return summary


def install_stop_signals(stop_requested: threading.Event) -> None:
    """SIGTERM and the first SIGINT ask the worker to stop after checkpointing."""

    def _request_stop(signum: int, _frame: object) -> None:
        log.warning("signal %d: stopping after the current checkpoint", signum)
        stop_requested.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C interrupts

    signal.signal(signal.SIGTERM, _request_stop)
    signal.signal(signal.SIGINT, _request_stop)
