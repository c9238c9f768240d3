"""Worker loop, job context, lease keeping, local-worker placement, provenance.

No training job runs here: the callables passed as `execute_batch` only raise, stop or
inspect the contexts, to drive the worker's outcome handling (`one_by_one` makes a batch
job of a single-run fake). Runs end to end with the real job
are in tests that need `tasrp.training.job`.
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
from dbfixtures import claim_one, tiny_grid
from entrypoint import ROOT
from sqlalchemy import select, update

from tasrp.contract import EvaluationRow, JobContext, JobStopped, LeaseLost
from tasrp.platform.executors import (
    default_worker_count,
    device_groups,
    start_local_workers,
    visible_gpus,
    worker_environments,
)
from tasrp.platform.provenance import capture, git_state, package_versions
from tasrp.platform.queue import enqueue_grid
from tasrp.platform.worker import (
    DatabaseJobContext,
    WorkerOptions,
    batch_limit,
    install_stop_signals,
    run_worker,
)
from tasrp.store.clock import db_epoch
from tasrp.store.schema import Attempt, Run


def _run(db, run_id: int = 1) -> Run:
    with db.session(write=False) as session:
        return session.get(Run, run_id)


def one_by_one(execute):
    """A batch job running the single-run fake `execute(config, ctx)` for each member."""

    def run(configs, contexts, on_outcome=None):
        outcomes = []
        for config, ctx in zip(configs, contexts, strict=True):
            try:
                execute(config, ctx)
            except Exception as err:
                outcomes.append(err)
            else:
                outcomes.append(None)
        return outcomes

    return run


RETURNS = one_by_one(lambda config, ctx: None)  # a job that returns at once, writing nothing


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

    summary = run_worker(_options(db_target, tmp_path), execute_batch=one_by_one(broken))
    assert calls == [0, 0]
    assert (summary.retried, summary.failed, summary.done) == ([1], [1], [])
    run = _run(db)
    assert (run.status, run.attempts) == ("failed", 2)
    assert run.error.startswith("attempt 2: Traceback")
    assert "RuntimeError: simulated crash in the job" in run.error


def test_a_job_that_writes_no_evaluations_is_not_marked_done(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=1))
    summary = run_worker(_options(db_target, tmp_path), execute_batch=RETURNS)
    assert summary.failed == [1]
    run = _run(db)
    assert run.status == "failed"
    assert "without 6 evaluation round(s): random round 0, random round 1" in run.error


def test_the_worker_log_gets_a_line_at_each_phase_of_a_run(db, db_target, tmp_path, caplog):
    """compiling when the attempt starts, training at the cadence, evaluating scenario k of
    3 as each scenario starts, done at the end: `tasrp run`'s lines (run_line)."""
    enqueue_grid(db, tiny_grid(seeds="[0]"))  # 384 env steps an iteration, 3 iterations

    def trains_and_evaluates(config, ctx):
        for step in (384, 768, 1152):
            ctx.report_progress(step, 1152, 100.0)
        for scenario in config.eval.scenarios:  # one at a time, as the job writes them
            ctx.write_evaluations(_scenario_rounds(config, scenario))

    caplog.set_level("INFO", logger="tasrp.platform.worker")
    summary = run_worker(
        _options(db_target, tmp_path), execute_batch=one_by_one(trains_and_evaluates)
    )
    assert summary.done == [1]
    label = "run 1 mappo mixed clean s0"
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith(label)]
    assert lines == [
        f"{label}: compiling 0/1.15k env steps (0 %)",
        f"{label}: training 384/1.15k env steps (33 %), 100 steps/s, ETA 8s",
        f"{label}: training 768/1.15k env steps (67 %), 100 steps/s, ETA 4s",
        f"{label}: evaluating scenario 1 of 3 1.15k/1.15k env steps (100 %)",
        f"{label}: evaluating scenario 2 of 3 1.15k/1.15k env steps (100 %)",
        f"{label}: evaluating scenario 3 of 3 1.15k/1.15k env steps (100 %)",
        f"{label}: done 1.15k/1.15k env steps (100 %)",
    ]


def _scenario_rounds(config, scenario: str) -> list[EvaluationRow]:
    """Every round of one scenario of the run's protocol."""
    return [
        EvaluationRow(
            scenario=scenario, round=index, instances=config.eval.instances, success_rate=0.5,
            obstacle_crash_rate=0.0, boundary_crash_rate=0.0, inter_uav_collisions=0,
        )
        for index in range(config.eval.rounds)
    ]


def test_a_stopped_job_goes_back_to_the_queue_without_using_an_attempt(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=1))
    stop = threading.Event()

    def stops(config, ctx):
        stop.set()  # as a SIGTERM would
        assert ctx.should_stop()
        raise JobStopped

    summary = run_worker(
        _options(db_target, tmp_path), execute_batch=one_by_one(stops), stop_requested=stop
    )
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

    run_worker(_options(db_target, tmp_path, max_runs=1), execute_batch=one_by_one(inspect))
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

    options = _options(db_target, tmp_path, max_runs=1)
    summary = run_worker(options, execute_batch=one_by_one(loses_lease))
    assert summary.lost == [1]
    run = _run(db)
    assert (run.status, run.worker_id, run.attempts, run.error) == ("running", "w-other", 2, None)


def test_writes_through_a_lost_context_raise_lease_lost(db, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    lease = claim_one(db, "w")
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
        observed["other"] = claim_one(db, "w-other", lease_seconds=30)
        observed["extended"] = _run(db).lease_expires_at - first
        raise JobStopped

    options = _options(db_target, tmp_path, max_runs=1, lease_seconds=0.8)
    run_worker(options, execute_batch=one_by_one(long_job))
    assert observed["other"] is None
    assert observed["extended"] > 1.0


def test_the_worker_waits_for_a_running_run_and_takes_it_when_its_lease_expires(
    db, db_target, tmp_path
):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=2))
    claim_one(db, "w-dead", lease_seconds=0.5)  # a worker that will never heartbeat

    def broken(config, ctx):
        raise RuntimeError("boom")

    summary = run_worker(_options(db_target, tmp_path), execute_batch=one_by_one(broken))
    assert summary.failed == [1]  # attempt 2 was this worker's
    assert _run(db).attempts == 2


def test_an_error_raised_once_a_stop_was_requested_releases_the_run(db, db_target, tmp_path):
    """The stop's signal also kills the compiler a job waits on: that error releases the run
    (queued again, no attempt spent; one attempt allowed here), an error before the stop
    does not."""
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=1))
    stop = threading.Event()

    def interrupted(config, ctx):
        if config.seed == 1:
            stop.set()  # the signal arrives while the job waits on a compiler
        raise RuntimeError("INTERNAL: ptxas exited with non-zero error code 2")

    summary = run_worker(_options(db_target, tmp_path), execute_batch=one_by_one(interrupted),
                         stop_requested=stop)
    assert (summary.failed, summary.released) == ([1], [2])
    assert (_run(db, 2).status, _run(db, 2).error) == ("queued", None)
    assert _run(db, 1).status == "failed" and "ptxas" in _run(db, 1).error


def test_a_worker_with_nothing_to_do_leaves_at_once(db, db_target, tmp_path):
    started = time.monotonic()
    summary = run_worker(_options(db_target, tmp_path), execute_batch=RETURNS)
    assert summary.handled == 0 and time.monotonic() - started < 5


def test_an_unknown_experiment_is_a_key_error(db, db_target, tmp_path):
    with pytest.raises(KeyError):
        run_worker(_options(db_target, tmp_path, experiments=("nope",)), execute_batch=RETURNS)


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


def test_each_worker_gets_the_device_group_of_the_gpu_it_is_pinned_to():
    assert device_groups(3, ["4", "7"], "h-1") == ["h-1-gpu4", "h-1-gpu7", "h-1-gpu4"]
    assert device_groups(2, ["0", "1"], "h-1") == ["h-1-gpu0", "h-1-gpu1"]
    assert device_groups(2, [], "h-1") == ["h-1-cpu", "h-1-cpu"]  # all share the CPU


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
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()
    record = capture(with_device=False)
    assert record.git_commit == head and isinstance(record.git_dirty, bool)
    import sqlalchemy

    assert record.package_versions["sqlalchemy"] == sqlalchemy.__version__
    assert record.python_version == ".".join(map(str, sys.version_info[:3]))
    assert (record.device_kind, record.device_name) == (None, None)


def test_provenance_without_git_reads_the_image_build_variables(monkeypatch, tmp_path):
    import tasrp.platform.provenance as provenance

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
    run_worker(_options(db_target, tmp_path, max_runs=1), execute_batch=RETURNS)
    with db.session(write=False) as session:
        commit, versions, python = session.execute(
            select(Run.git_commit, Run.package_versions, Run.python_version)
        ).one()
    assert commit == capture(with_device=False).git_commit
    assert "sqlalchemy" in versions and python == ".".join(map(str, sys.version_info[:3]))


# Batches of several runs: `execute_batch` fakes that write every evaluation round (or fail,
# or stop).


def _complete(config, ctx) -> None:
    """What a finished run writes: every (scenario, round) of its protocol."""
    ctx.write_evaluations(
        [row for scenario in config.eval.scenarios for row in _scenario_rounds(config, scenario)]
    )


def _batches_fixture(db) -> None:
    """Runs 1 mappo seed 0, 2 tasrp seed 0 (grid `a`), 3 and 4 mappo seeds 1, 2 (grid `b`,
    whose seed 0 is run 1): three runs of one batch key, not contiguous, and another key."""
    enqueue_grid(db, tiny_grid(name="a", algorithms="[mappo, tasrp]", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="b", seeds="[0, 1, 2]"))


def test_a_batch_trains_the_runs_of_one_batch_key_in_one_call(db, db_target, tmp_path):
    _batches_fixture(db)
    calls = []

    def group(configs, contexts, on_outcome=None):
        calls.append([(ctx.lease.run_id, config.algorithm, config.seed)
                      for config, ctx in zip(configs, contexts, strict=True)])
        assert len({ctx.checkpoint_dir for ctx in contexts}) == len(contexts)
        for config, ctx in zip(configs, contexts, strict=True):
            assert _run(db, ctx.lease.run_id).status == "running"
            _complete(config, ctx)
        return [None] * len(configs)

    summary = run_worker(_options(db_target, tmp_path, batch=3), execute_batch=group)
    assert calls == [[(1, "mappo", 0), (3, "mappo", 1), (4, "mappo", 2)], [(2, "tasrp", 0)]]
    assert sorted(summary.done) == [1, 2, 3, 4] and summary.handled == 4
    runs = [_run(db, i) for i in (1, 2, 3, 4)]
    assert [(r.status, r.attempts) for r in runs] == [("done", 1)] * 4  # none claimed twice
    assert all(r.git_commit == capture(with_device=False).git_commit for r in runs)


def test_a_members_device_time_is_its_share_among_the_attempts_of_its_device_group(
    db, db_target, tmp_path
):
    # Issue 31: a sibling worker on the same GPU holds run 2, then idles for the second half
    # of the batch's time; the batch of three shares the card with it, then has it alone.
    _batches_fixture(db)
    group = "host-9-gpu0"
    claim_one(db, "w-sibling", run_id=2, device_group=group)

    def planted(configs, contexts, on_outcome=None):
        with db.session() as session:  # 3,000 s pass; the sibling's attempt ends at 1,500
            now = session.scalar(select(db_epoch()))
            session.execute(update(Attempt).values(started_at=now - 3000.0))
            session.execute(
                update(Attempt).where(Attempt.run_id == 2).values(
                    outcome="done", ended_at=now - 1500.0
                )
            )
        for config, ctx in zip(configs, contexts, strict=True):
            _complete(config, ctx)
        return [None] * len(configs)

    options = _options(db_target, tmp_path, batch=3, device_group=group, max_runs=3)
    run_worker(options, execute_batch=planted)
    share = (1500.0 / 4 + 1500.0 / 3) / 3000.0  # was 1 / (3 members x 2 workers)
    for run in (_run(db, i) for i in (1, 3, 4)):
        assert run.status == "done" and run.wall_time_s > 0
        assert run.device_time_s == pytest.approx(run.wall_time_s * share, rel=1e-3)
    with db.session(write=False) as session:
        groups = session.scalars(select(Attempt.device_group).order_by(Attempt.run_id)).all()
    assert groups == [group] * 4
    for bad in ("", "   ", "x" * 201, "gpu\n0"):
        with pytest.raises(ValueError, match="device group"):
            run_worker(_options(db_target, tmp_path, device_group=bad), execute_batch=RETURNS)


def test_batches_stay_within_size_and_max_runs(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2, 3, 4]"))
    sizes = []

    def group(configs, contexts, on_outcome=None):
        sizes.append([config.seed for config in configs])
        for config, ctx in zip(configs, contexts, strict=True):
            _complete(config, ctx)
        return [None] * len(configs)

    options = _options(db_target, tmp_path, batch=2, max_runs=3)
    summary = run_worker(options, execute_batch=group)
    assert sizes == [[0, 1], [2]] and summary.done == [1, 2, 3]
    assert _run(db, 4).status == "queued"


def test_each_member_of_a_batch_gets_its_own_outcome(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", max_attempts=2))
    calls = []

    def group(configs, contexts, on_outcome=None):
        calls.append([config.seed for config in configs])
        outcomes = []
        for config, ctx in zip(configs, contexts, strict=True):
            if config.seed == 1:
                outcomes.append(RuntimeError("seed 1 broke"))
            else:
                _complete(config, ctx)
                outcomes.append(None)
        return outcomes

    summary = run_worker(_options(db_target, tmp_path, batch=3), execute_batch=group)
    assert calls == [[0, 1, 2], [1]]  # the retry of seed 1 alone (nothing else queued)
    assert (summary.done, summary.retried, summary.failed) == ([1, 3], [2], [2])
    assert [(r.status, r.attempts) for r in (_run(db, 1), _run(db, 2), _run(db, 3))] == [
        ("done", 1), ("failed", 2), ("done", 1)
    ]
    assert _run(db, 2).error.startswith("attempt 2: RuntimeError: seed 1 broke")


def test_a_stopped_batch_goes_back_to_the_queue_without_using_attempts(
    db, db_target, tmp_path
):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", max_attempts=1))
    stop = threading.Event()

    def stops(configs, contexts, on_outcome=None):
        stop.set()
        assert all(ctx.should_stop() for ctx in contexts)
        return [JobStopped("stopped")] * len(configs)

    summary = run_worker(
        _options(db_target, tmp_path, batch=3), execute_batch=stops, stop_requested=stop
    )
    assert summary.released == [1, 2, 3]
    assert [(r.status, r.attempts) for r in (_run(db, i) for i in (1, 2, 3))] == [
        ("queued", 0)
    ] * 3


def test_outcomes_reported_early_are_recorded_at_once(db, db_target, tmp_path):
    """A partner execute_batch leaves out (its checkpoint at another iteration: JobStopped)
    is back in the queue, attempt not counted, before the others train; a member evaluated
    first is done before the next one is."""
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", max_attempts=1))
    seen = []

    def group(configs, contexts, on_outcome=None):
        on_outcome(1, JobStopped("checkpoint at iteration 2, its batch's lead at 0"))
        seen.append([(r.status, r.attempts) for r in (_run(db, i) for i in (1, 2, 3))])
        _complete(configs[0], contexts[0])
        on_outcome(0, None)
        on_outcome(0, RuntimeError("reported twice: the first report holds"))
        seen.append([_run(db, i).status for i in (1, 2, 3)])
        _complete(configs[2], contexts[2])
        return [None, JobStopped("again"), None]

    summary = run_worker(_options(db_target, tmp_path, batch=3, max_runs=3),
                         execute_batch=group)
    assert seen == [[("running", 1), ("queued", 0), ("running", 1)],
                    ["done", "queued", "running"]]
    assert (sorted(summary.done), summary.released) == ([1, 3], [2])
    assert [(_run(db, i).status, _run(db, i).attempts) for i in (1, 2, 3)] == [
        ("done", 1), ("queued", 0), ("done", 1)
    ]


def test_a_batch_that_raises_fails_every_member_and_a_lost_member_is_left(
    db, db_target, tmp_path
):
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=1))

    def raises(configs, contexts, on_outcome=None):
        raise RuntimeError("the whole batch broke")

    summary = run_worker(_options(db_target, tmp_path, batch=2), execute_batch=raises)
    assert summary.failed == [1, 2]
    assert all("the whole batch broke" in _run(db, i).error for i in (1, 2))

    enqueue_grid(db, tiny_grid(name="again", seeds="[5, 6]"))

    def loses_second(configs, contexts, on_outcome=None):
        with db.session() as session:  # another worker reclaimed the second member
            session.execute(update(Run).where(Run.id == contexts[1].lease.run_id)
                            .values(worker_id="w-other"))
        _complete(configs[0], contexts[0])
        with pytest.raises(LeaseLost):
            contexts[1].heartbeat()
        return [None, LeaseLost("taken")]

    options = _options(db_target, tmp_path, batch=2, experiments=("again",), max_runs=2)
    summary = run_worker(options, execute_batch=loses_second)
    assert (summary.done, summary.lost) == ([3], [4])
    assert (_run(db, 4).status, _run(db, 4).worker_id) == ("running", "w-other")


def test_local_workers_are_started_with_the_batch_size(monkeypatch, tmp_path):
    started = []

    class FakePopen:
        def __init__(self, command, **kwargs):
            started.append((command, kwargs["env"]))

    monkeypatch.setattr("tasrp.platform.executors.subprocess.Popen", FakePopen)
    workers = start_local_workers(
        "sqlite:///secret.db", 2, experiments=["e"], checkpoints=tmp_path, lease_seconds=30.0,
        log_dir=tmp_path / "logs", gpus=[], batch=3,
    )
    for worker in workers:
        worker.close()
    assert [command[command.index("--batch") + 1] for command, _ in started] == ["3", "3"]
    groups = [command[command.index("--device-group") + 1] for command, _ in started]
    assert groups == [f"{os.uname().nodename}-{os.getpid()}-cpu"] * 2  # both on the CPU
    assert all(env["TASRP_DB"] == "sqlite:///secret.db" for _, env in started)
    started.clear()
    for worker in start_local_workers(
        "sqlite:///secret.db", 1, experiments=["e", "f"], checkpoints=tmp_path,
        lease_seconds=30.0, log_dir=tmp_path / "logs", gpus=[],
    ):
        worker.close()
    [(command, _)] = started
    named = [command[i + 1] for i, arg in enumerate(command) if arg == "--experiment"]
    assert named == ["e", "f"]


def test_a_batch_below_one_is_refused_and_auto_is_one_on_the_cpu(db, db_target, tmp_path):
    for bad in (0, -1, "x", True):
        with pytest.raises(ValueError, match="batch must be"):
            run_worker(_options(db_target, tmp_path, batch=bad), execute_batch=RETURNS)
    assert batch_limit(_options(db_target, tmp_path, batch=4, run_id=2)) == 1
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]"))
    sizes = []

    def batch(configs, contexts, on_outcome=None):
        sizes.append(len(configs))
        return [JobStopped("stopped")] * len(configs)

    run_worker(_options(db_target, tmp_path, batch="auto", max_runs=3), execute_batch=batch)
    assert sizes == [1, 1, 1]  # the CPU


def test_auto_batch_fills_the_gpus_free_memory_up_to_21(monkeypatch):
    from tasrp.config import make_run_config
    from tasrp.platform import batch_size

    class Device:
        def __init__(self, platform, stats):
            self.platform, self.stats = platform, stats

        def memory_stats(self):
            return self.stats

    monkeypatch.setattr(batch_size, "run_memory_estimate", lambda config: 100)
    config = make_run_config("tasrp")
    gpu = lambda free: Device("gpu", {"bytes_limit": 1000 + free, "bytes_in_use": 1000})  # noqa: E731
    assert batch_size.auto_batch_size(config, gpu(1050)) == 10
    assert batch_size.auto_batch_size(config, gpu(10**9)) == 21
    assert batch_size.auto_batch_size(config, gpu(50)) == 1  # one run is always tried
    assert batch_size.auto_batch_size(config, Device("gpu", None)) == 1  # no statistics
    assert batch_size.auto_batch_size(config, Device("cpu", {"bytes_limit": 10**12})) == 1


def test_an_explicit_batch_is_checked_against_the_free_memory(monkeypatch):
    from tasrp.config import make_run_config
    from tasrp.platform import batch_size

    class Device:
        def __init__(self, platform, stats=None):
            self.platform, self.stats = platform, stats

        def memory_stats(self):
            return self.stats

    monkeypatch.setattr(batch_size, "run_memory_estimate", lambda config: 2**30)
    config = make_run_config("tasrp")
    gpu = Device("gpu", {"bytes_limit": 11 * 2**30, "bytes_in_use": 2**30})  # 10 GiB free
    batch_size.check_batch_fits(config, 10, gpu)
    with pytest.raises(batch_size.BatchTooLargeError) as refused:
        batch_size.check_batch_fits(config, 11, gpu)
    assert str(refused.value) == (
        "--batch 11: 11 tasrp runs need about 11.0 GiB, the device's free memory is 10.0 GiB "
        "(holds 10); ask for fewer or --batch auto"
    )
    batch_size.check_batch_fits(config, 10**6, Device("gpu"))  # no statistics: not refused
    batch_size.check_batch_fits(config, 1, Device("gpu", {"bytes_limit": 0}))  # one is tried
    monkeypatch.setattr(batch_size, "available_host_bytes", lambda: 3 * 2**30)
    assert batch_size.batch_capacity(config, Device("cpu")) == 3
    with pytest.raises(batch_size.BatchTooLargeError, match="the host's available memory"):
        batch_size.check_batch_fits(config, 4, Device("cpu"))
    assert batch_size.auto_batch_size(config, Device("cpu")) == 1  # auto stays 1 on the CPU


def test_a_run_whose_config_cannot_be_rebuilt_fails_alone_for_good(db, db_target, tmp_path):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", max_attempts=3))
    with db.session() as session:  # a config this code cannot rebuild, leading the queue
        session.execute(update(Run).where(Run.id == 1).values(config_json='{"algorithm": 1}'))
    batches = []

    def batch(configs, contexts, on_outcome=None):
        batches.append([ctx.lease.run_id for ctx in contexts])
        for config, ctx in zip(configs, contexts, strict=True):
            _complete(config, ctx)
        return [None] * len(configs)

    summary = run_worker(_options(db_target, tmp_path, batch=3), execute_batch=batch)
    assert batches == [[2, 3]] and (summary.failed, summary.done) == ([1], [2, 3])
    assert (_run(db, 1).status, _run(db, 1).attempts) == ("failed", 1)
    assert "cannot rebuild the run config" in _run(db, 1).error
