"""Worker loop, job context, lease keeping, local-worker placement, provenance.

No training job runs here: the callables passed as `execute` only raise, stop or inspect
the context, to drive the worker's outcome handling. Runs end to end with the real job
are in tests that need `tasrp.job`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from dbfixtures import tiny_grid
from sqlalchemy import select, update

from tasrp.executors import default_worker_count, visible_gpus, worker_environments
from tasrp.jobs import JobContext, JobStopped, LeaseLost
from tasrp.provenance import capture, git_state, package_versions
from tasrp.queue import claim_run, enqueue_grid
from tasrp.store.schema import Run
from tasrp.worker import (
    DatabaseJobContext,
    JobUnavailableError,
    WorkerOptions,
    install_stop_signals,
    load_execute_run,
    run_worker,
)


def _run(db, run_id: int = 1) -> Run:
    with db.session(write=False) as session:
        return session.get(Run, run_id)


def _options(db_target: str, tmp_path: Path, **kw) -> WorkerOptions:
    return WorkerOptions(
        db=db_target, worker_id="w-test", checkpoints=tmp_path / "ckpt", poll_seconds=0.1,
        capture_device=False, **kw,
    )


def test_a_failing_job_is_retried_then_failed_with_its_traceback(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=2))
    calls = []

    def broken(config, ctx):
        calls.append(config.seed)
        raise RuntimeError("simulated crash in the job")

    summary = run_worker(_options(db_target, tmp_path), execute=broken)
    assert calls == [0, 0]
    assert (summary.retried, summary.failed, summary.done) == ([1], [1], [])
    run = _run(db)
    assert (run.status, run.attempts) == ("failed", 2)
    assert run.error.startswith("attempt 2: Traceback")
    assert "RuntimeError: simulated crash in the job" in run.error


def test_a_job_that_writes_no_evaluations_is_not_marked_done(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=1))
    summary = run_worker(_options(db_target, tmp_path), execute=lambda config, ctx: None)
    assert summary.failed == [1]
    run = _run(db)
    assert run.status == "failed"
    assert "without 6 evaluation round(s): random round 0, random round 1" in run.error


def test_a_stopped_job_goes_back_to_the_queue_without_using_an_attempt(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=1))
    stop = threading.Event()

    def stops(config, ctx):
        stop.set()  # as a SIGTERM would
        assert ctx.should_stop()
        raise JobStopped

    summary = run_worker(_options(db_target, tmp_path), execute=stops, stop_requested=stop)
    assert summary.released == [1]
    assert [(r.status, r.attempts) for r in (_run(db, 1), _run(db, 2))] == [
        ("queued", 0), ("queued", 0)
    ]


def test_the_context_gives_a_per_run_checkpoint_dir_and_the_run_config(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[3]"))
    seen = {}

    def inspect(config, ctx):
        seen.update(seed=config.seed, dir=ctx.checkpoint_dir, protocol=isinstance(ctx, JobContext))
        ctx.heartbeat()
        ctx.report_progress(384, 1152, 250.0)
        raise JobStopped

    run_worker(_options(db_target, tmp_path, max_runs=1), execute=inspect)
    config_hash = _run(db).config_hash
    assert seen == {"seed": 3, "dir": tmp_path / "ckpt" / config_hash, "protocol": True}
    assert seen["dir"].is_dir()
    assert (_run(db).env_steps_done, _run(db).steps_per_second) == (384, 250.0)


def test_a_run_taken_away_mid_job_is_left_to_its_new_owner(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]"))

    def loses_lease(config, ctx):
        with db.session() as session:  # what a reclaim by another worker does
            session.execute(update(Run).values(worker_id="w-other", attempts=Run.attempts + 1))
        assert not ctx.should_stop()
        ctx.heartbeat()

    summary = run_worker(_options(db_target, tmp_path, max_runs=1), execute=loses_lease)
    assert summary.lost == [1]
    run = _run(db)
    assert (run.status, run.worker_id, run.attempts, run.error) == ("running", "w-other", 2, None)


def test_writes_through_a_lost_context_raise_lease_lost(db, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    lease = claim_run(db, "w")
    lost = threading.Event()
    ctx = DatabaseJobContext(db, lease, tmp_path, 30.0, threading.Event(), lost)
    ctx.write_curves([(384, "loss", 1.0)])
    lost.set()
    assert ctx.should_stop()
    for call in (ctx.heartbeat, lambda: ctx.write_curves([(768, "loss", 0.5)]),
                 lambda: ctx.report_progress(1, 2, 3.0)):
        with pytest.raises(LeaseLost):
            call()


def test_the_lease_is_kept_alive_while_a_long_job_runs(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    observed = {}

    def long_job(config, ctx):
        first = _run(db).lease_expires_at
        time.sleep(2.0)  # 2.5 lease lengths: only the heartbeat thread keeps it
        observed["other"] = claim_run(db, "w-other", lease_seconds=30)
        observed["extended"] = _run(db).lease_expires_at - first
        raise JobStopped

    run_worker(_options(db_target, tmp_path, max_runs=1, lease_seconds=0.8), execute=long_job)
    assert observed["other"] is None
    assert observed["extended"] > 1.0


def test_the_worker_waits_for_a_running_run_and_takes_it_when_its_lease_expires(
    db, db_target, tmp_path
):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=2))
    claim_run(db, "w-dead", lease_seconds=0.5)  # a worker that will never heartbeat

    def broken(config, ctx):
        raise RuntimeError("boom")

    summary = run_worker(_options(db_target, tmp_path), execute=broken)
    assert summary.failed == [1]  # attempt 2 was this worker's
    assert _run(db).attempts == 2


def test_a_worker_with_nothing_to_do_leaves_at_once(db, db_target, tmp_path):
    started = time.monotonic()
    summary = run_worker(_options(db_target, tmp_path), execute=lambda c, x: None)
    assert summary.handled == 0 and time.monotonic() - started < 5


def test_an_unknown_experiment_is_a_key_error(db, db_target, tmp_path):
    with pytest.raises(KeyError):
        run_worker(_options(db_target, tmp_path, experiment="nope"), execute=lambda c, x: None)


def test_missing_job_module_is_reported(monkeypatch):
    monkeypatch.setitem(sys.modules, "tasrp.job", None)
    with pytest.raises(JobUnavailableError, match=r"tasrp\.job\.execute_run"):
        load_execute_run()


def test_stop_signals_set_the_stop_flag():
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    stop = threading.Event()
    try:
        install_stop_signals(stop)
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 5
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stop.is_set()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def test_local_workers_are_pinned_one_per_gpu():
    envs = worker_environments(2, ["0", "1"], {"PATH": "/bin"})
    assert [e["CUDA_VISIBLE_DEVICES"] for e in envs] == ["0", "1"]
    assert all("XLA_PYTHON_CLIENT_PREALLOCATE" not in e and e["PATH"] == "/bin" for e in envs)


def test_workers_sharing_gpus_do_not_preallocate():
    envs = worker_environments(3, ["4", "7"], {})
    assert [e["CUDA_VISIBLE_DEVICES"] for e in envs] == ["4", "7", "4"]
    assert {e["XLA_PYTHON_CLIENT_PREALLOCATE"] for e in envs} == {"false"}


def test_cpu_workers_are_not_pinned():
    assert worker_environments(2, [], {"A": "1"}) == [{"A": "1"}, {"A": "1"}]
    assert default_worker_count([]) == 1 and default_worker_count(["0", "1", "2"]) == 3


def test_visible_gpus_follow_cuda_visible_devices(monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "2, 5")
    assert visible_gpus() == ["2", "5"]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    assert visible_gpus() == []


def test_provenance_records_this_checkout_and_its_packages():
    head = subprocess.run(
        ["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    record = capture(with_device=False)
    assert record.git_commit == head and isinstance(record.git_dirty, bool)
    import sqlalchemy

    assert record.package_versions["sqlalchemy"] == sqlalchemy.__version__
    assert record.python_version == ".".join(map(str, sys.version_info[:3]))
    assert (record.device_kind, record.device_name) == (None, None)


def test_provenance_without_git_reads_the_image_build_variables(monkeypatch, tmp_path):
    import tasrp.provenance as provenance

    monkeypatch.setattr(provenance, "_SOURCE_ROOT", tmp_path)  # not a checkout
    monkeypatch.setenv("TASRP_GIT_COMMIT", "abc123")
    monkeypatch.setenv("TASRP_GIT_DIRTY", "1")
    assert git_state() == ("abc123", True)
    monkeypatch.setenv("TASRP_GIT_DIRTY", "0")
    assert git_state() == ("abc123", False)
    monkeypatch.setenv("TASRP_GIT_COMMIT", "")  # build args left empty
    monkeypatch.setenv("TASRP_GIT_DIRTY", "")
    assert git_state() == (None, None)


def test_declared_commit_wins_over_the_checkouts_git(monkeypatch):
    """On the GPU machine the copied tree may hold a stale .git: the commit scripts/gpu.sh
    declares is what ran."""
    monkeypatch.setenv("TASRP_GIT_COMMIT", "88f815b")
    monkeypatch.setenv("TASRP_GIT_DIRTY", "0")
    assert git_state() == ("88f815b", False)


def test_package_versions_skip_what_is_not_installed():
    versions = package_versions(("sqlalchemy", "no-such-distribution-tasrp"))
    assert list(versions) == ["sqlalchemy"]


def test_device_is_read_from_jax():
    record = capture(with_device=True)
    import jax

    device = jax.devices()[0]
    assert record.device_kind == device.platform
    assert record.device_name == f"{device.device_kind} x{len(jax.devices())}"


def test_provenance_is_stored_on_the_run(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    run_worker(_options(db_target, tmp_path, max_runs=1), execute=lambda c, x: None)
    with db.session(write=False) as session:
        commit, versions, python = session.execute(
            select(Run.git_commit, Run.package_versions, Run.python_version)
        ).one()
    assert commit == capture(with_device=False).git_commit
    assert "sqlalchemy" in versions and python == ".".join(map(str, sys.version_info[:3]))
