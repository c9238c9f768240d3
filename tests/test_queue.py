"""Run queue: idempotent queuing, atomic claims across processes, leases, bounded retries."""

from __future__ import annotations

import multiprocessing
import time

import pytest
from dbfixtures import claim_one, tiny_grid
from sqlalchemy import func, select, update

from tasrp.contract import LeaseLost
from tasrp.platform.queue import (
    claim_batch,
    complete_run,
    device_share,
    enqueue_grid,
    experiment_id,
    fail_run,
    heartbeat,
    queued_runs,
    record_provenance,
    release_run,
    report_progress,
    same_batch,
    status_counts,
)
from tasrp.store.database import open_database
from tasrp.store.schema import Attempt, Experiment, ExperimentRun, Run


def _count(db, table) -> int:
    with db.session(write=False) as session:
        return session.scalar(select(func.count()).select_from(table))


def _run(db, run_id: int) -> Run:
    with db.session(write=False) as session:
        return session.get(Run, run_id)


def _runs(db) -> list[Run]:
    with db.session(write=False) as session:
        return list(session.scalars(select(Run).order_by(Run.id)))


def _attempts(db, run_id: int) -> list[Attempt]:
    with db.session(write=False) as session:
        query = select(Attempt).where(Attempt.run_id == run_id).order_by(Attempt.number)
        return list(session.scalars(query))


def test_queuing_a_grid_twice_adds_no_rows(db):
    grid = tiny_grid(seeds="[0, 1, 2]", algorithms="[mappo, tasrp]")
    first = enqueue_grid(db, grid)
    assert (first.cells, first.added, first.existing) == (6, 6, 0)
    counts = [_count(db, t) for t in (Run, Experiment, ExperimentRun)]
    second = enqueue_grid(db, grid)
    assert (second.added, second.existing, second.unlinked) == (0, 6, 0)
    assert [_count(db, t) for t in (Run, Experiment, ExperimentRun)] == counts == [6, 1, 6]


def test_changing_one_value_adds_exactly_the_new_cells(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", algorithms="[mappo, tasrp]"))
    report = enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", algorithms="[mappo, tasrp]"))
    assert (report.added, report.existing) == (2, 4)  # seed 2 for both algorithms
    assert _count(db, Run) == 6
    with db.session(write=False) as session:
        new = session.execute(select(Run.algorithm, Run.seed).where(Run.id > 4)).all()
    assert sorted(new) == [("mappo", 2), ("tasrp", 2)]


def test_changing_a_base_value_makes_new_runs_and_keeps_old_results(db):
    enqueue_grid(db, tiny_grid(num_envs=16))
    report = enqueue_grid(db, tiny_grid(num_envs=32))
    assert (report.added, report.existing, report.unlinked) == (2, 0, 2)
    assert _count(db, Run) == 4  # the 16-env runs stay, outside the experiment now
    assert _count(db, ExperimentRun) == 2


def test_a_run_shared_by_two_grids_is_one_run(db):
    enqueue_grid(db, tiny_grid(name="main", algorithms="[mappo, tasrp]", seeds="[0]"))
    report = enqueue_grid(db, tiny_grid(name="noise", noise="[clean, noisy]", seeds="[0]"))
    assert (report.added, report.existing) == (1, 1)  # mappo-clean-0 is shared
    assert _count(db, Run) == 3 and _count(db, ExperimentRun) == 4
    assert status_counts(db, experiment_id(db, "noise"))["queued"] == 2


def test_claims_take_runs_oldest_first_then_none(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]"))
    leases = [claim_one(db, "w", lease_seconds=30) for _ in range(3)]
    assert [lease.run_id for lease in leases] == [1, 2, 3]
    assert all(lease.attempt == 1 for lease in leases)
    assert claim_one(db, "w", lease_seconds=30) is None
    run = _run(db, 1)
    assert (run.status, run.worker_id, run.attempts) == ("running", "w", 1)
    assert run.lease_expires_at == pytest.approx(run.heartbeat_at + 30, abs=1e-3)


def test_claims_can_be_scoped_to_an_experiment_or_a_run(db):
    enqueue_grid(db, tiny_grid(name="a", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="b", seeds="[1, 2]"))
    only_b = experiment_id(db, "b")
    assert claim_one(db, "w", experiment=only_b).run_id == 2
    assert claim_one(db, "w", run_id=1).run_id == 1
    assert claim_one(db, "w", run_id=1) is None  # already taken
    assert claim_one(db, "w", experiment=only_b).run_id == 3
    assert claim_one(db, "w", experiment=only_b) is None


def test_claims_and_counts_can_span_several_experiments_a_shared_run_once(db):
    """Grids a (seed 0), b (seeds 0, 1: its seed 0 is a's run 1) and c (seed 2): a scope of
    a and b claims runs 1 and 2 as one batch, never c's run 3, and counts two runs."""
    enqueue_grid(db, tiny_grid(name="a", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="b", seeds="[0, 1]"))
    enqueue_grid(db, tiny_grid(name="c", seeds="[2]"))
    a_and_b = (experiment_id(db, "a"), experiment_id(db, "b"))
    assert status_counts(db, a_and_b)["queued"] == 2
    assert [lease.run_id for lease in claim_batch(db, "w", 5, experiment=a_and_b)] == [1, 2]
    assert claim_batch(db, "w", 5, experiment=a_and_b) == []
    assert status_counts(db, a_and_b)["running"] == 2
    assert [lease.run_id for lease in claim_batch(db, "w", 5)] == [3]


def test_heartbeat_extends_the_lease_on_the_database_clock(db):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    lease = claim_one(db, "w1", lease_seconds=30)
    first = _run(db, lease.run_id).lease_expires_at
    time.sleep(0.05)
    heartbeat(db, lease, lease_seconds=30)
    run = _run(db, lease.run_id)
    assert run.lease_expires_at > first
    assert run.lease_expires_at == pytest.approx(run.heartbeat_at + 30, abs=1e-3)
    assert claim_one(db, "w2", lease_seconds=30) is None  # a live lease is not reclaimed


def test_stale_lease_is_reclaimed_after_expiry(db):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    old = claim_one(db, "w1", lease_seconds=0.3)
    assert claim_one(db, "w2", lease_seconds=30) is None
    time.sleep(0.5)
    new = claim_one(db, "w2", lease_seconds=30)
    assert (new.run_id, new.attempt) == (old.run_id, 2)
    run = _run(db, new.run_id)
    assert (run.status, run.worker_id, run.attempts) == ("running", "w2", 2)
    assert "lease of worker w1 expired" in run.error
    # The first worker finds out at its next heartbeat, progress report or write.
    for stale_call in (
        lambda: heartbeat(db, old),
        lambda: report_progress(db, old, 10, 100, 5.0),
        lambda: complete_run(db, old, 1.0),
        lambda: fail_run(db, old, "late", 1.0),
        lambda: release_run(db, old, 1.0),
    ):
        with pytest.raises(LeaseLost):
            stale_call()
    assert _run(db, new.run_id).status == "running"


def test_expired_lease_after_the_last_attempt_fails_the_run(db):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=2))
    claim_one(db, "w1", lease_seconds=0.2)
    time.sleep(0.3)
    assert claim_one(db, "w2", lease_seconds=0.2).attempt == 2
    time.sleep(0.3)
    assert claim_one(db, "w3", lease_seconds=30) is None
    run = _run(db, 1)
    assert (run.status, run.attempts) == ("failed", 2)
    assert run.error.startswith("attempt 2: lease of worker w2 expired")
    assert run.finished_at is not None


def test_failures_are_retried_up_to_the_limit_with_the_error_stored(db):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=3))
    statuses = []
    for attempt in (1, 2, 3):
        lease = claim_one(db, f"w{attempt}")
        assert lease.attempt == attempt
        statuses.append(fail_run(db, lease, f"RuntimeError: boom {attempt}", 2.0))
        assert _run(db, 1).error == f"attempt {attempt}: RuntimeError: boom {attempt}"
    assert statuses == ["queued", "queued", "failed"]
    assert claim_one(db, "w4") is None
    run = _run(db, 1)
    assert (run.status, run.attempts, run.wall_time_s) == ("failed", 3, 6.0)


def test_permanent_failure_skips_the_retries(db):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=3))
    assert fail_run(db, claim_one(db, "w"), "bad config", 0.0, permanent=True) == "failed"
    assert claim_one(db, "w") is None


def test_retry_failed_requeues_with_a_fresh_budget(db):
    grid = tiny_grid(seeds="[0, 1]", max_attempts=1)
    enqueue_grid(db, grid)
    fail_run(db, claim_one(db, "w"), "boom", 0.0)
    complete_run(db, claim_one(db, "w"), 1.0)
    assert enqueue_grid(db, grid).requeued == 0
    assert enqueue_grid(db, grid, retry_failed=True).requeued == 1
    run = _run(db, 1)
    assert (run.status, run.attempts, run.error) == ("queued", 0, None)
    assert _run(db, 2).status == "done"  # finished runs are never redone


def test_release_gives_the_run_back_without_using_an_attempt(db):
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=1))
    release_run(db, claim_one(db, "w1"), 3.0)
    run = _run(db, 1)
    assert (run.status, run.attempts, run.wall_time_s) == ("queued", 0, 3.0)
    lease = claim_one(db, "w2")
    assert lease.attempt == 1
    report_progress(db, lease, 384, 1152, 1234.5)
    complete_run(db, lease, 2.0)
    run = _run(db, 1)
    assert (run.status, run.env_steps_done, run.total_env_steps) == ("done", 384, 1152)
    assert (run.steps_per_second, run.wall_time_s, run.error) == (1234.5, 5.0, None)
    assert run.lease_expires_at is None


def _elapse(db, seconds: float) -> None:
    """`seconds` pass for the attempt rows: every attempt's start and end move that much
    into the past (planted times; the database's clock is not waited on)."""
    with db.session() as session:
        session.execute(
            update(Attempt).values(
                started_at=Attempt.started_at - seconds, ended_at=Attempt.ended_at - seconds
            )
        )


def _device_times(db) -> list[float | None]:
    return [run.device_time_s for run in _runs(db)]


def test_device_share_is_the_mean_of_one_over_the_attempts_open():
    assert device_share(0.0, 10.0, []) == 1.0
    assert device_share(0.0, 10.0, [(-5.0, None)]) == 0.5  # open until the end
    assert device_share(0.0, 10.0, [(-5.0, 5.0)]) == pytest.approx(0.75)  # alone from 5
    assert device_share(0.0, 10.0, [(2.0, 4.0), (3.0, None)]) == pytest.approx(
        (2 * 1 + 1 * 1 / 2 + 1 * 1 / 3 + 6 * 1 / 2) / 10
    )
    assert device_share(0.0, 10.0, [(-9.0, -1.0), (10.0, None)]) == 1.0  # before, after
    assert device_share(3.0, 3.0, [(1.0, None), (2.0, 2.5)]) == 0.5  # no time: at the end


def test_a_worker_alone_has_the_device_and_its_batch_shares_it(db):
    # Workers without a device group share with no one but their own batch's members.
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2, 3]", max_attempts=2))
    batch = claim_batch(db, "w", 3)
    other = claim_one(db, "v")  # another worker, no group: its own device
    _elapse(db, 900.0)
    for lease in batch:
        complete_run(db, lease, 900.0)
    complete_run(db, other, 900.0)
    assert _device_times(db) == pytest.approx([300.0, 300.0, 300.0, 900.0], rel=1e-3)
    assert [run.wall_time_s for run in _runs(db)] == [900.0] * 4


def test_a_worker_whose_sibling_idles_has_the_device_alone_meanwhile(db):
    # Issue 31: two workers on one GPU; the second's queue runs dry half way. The first
    # used to be charged half of the card throughout (wall time / 2 workers).
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=2))
    busy = claim_one(db, "gpu0-w0", device_group="host-1-gpu0")
    sibling = claim_one(db, "gpu0-w1", device_group="host-1-gpu0")
    _elapse(db, 5000.0)
    complete_run(db, sibling, 5000.0)  # nothing left to claim: w1 idles from here
    _elapse(db, 5000.0)
    complete_run(db, busy, 10_000.0)
    assert _device_times(db) == pytest.approx([2500.0 + 5000.0, 2500.0], rel=1e-3)
    assert sum(_device_times(db)) == pytest.approx(10_000.0, rel=1e-3)  # the card's time
    assert [a.device_group for a in _attempts(db, 1) + _attempts(db, 2)] == ["host-1-gpu0"] * 2


def test_workers_busy_together_share_the_device_evenly_and_other_groups_do_not_count(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2, 3]", max_attempts=2))
    first = claim_one(db, "a", device_group="gpu0")
    second = claim_one(db, "b", device_group="gpu0")
    elsewhere = claim_one(db, "c", device_group="gpu1")
    _elapse(db, 1000.0)
    late = claim_one(db, "d", device_group="gpu0")  # joins for the last 1000 s
    _elapse(db, 1000.0)
    for lease, wall in ((first, 2000.0), (second, 2000.0), (elsewhere, 2000.0), (late, 1000.0)):
        complete_run(db, lease, wall)
    third = 1000.0 / 3
    assert _device_times(db) == pytest.approx(
        [500.0 + third, 500.0 + third, 2000.0, third], rel=1e-3
    )


def test_a_batch_and_a_sibling_share_the_device_by_attempts_open_summing_to_its_time(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2, 3]", max_attempts=2))
    batch = claim_batch(db, "w0", 3, device_group="gpu0")
    sibling = claim_one(db, "w1", device_group="gpu0")
    _elapse(db, 1200.0)
    fail_run(db, sibling, "crash", 1200.0)  # failed, released or done: the same share
    _elapse(db, 600.0)
    release_run(db, batch[0], 1800.0)
    for lease in batch[1:]:
        complete_run(db, lease, 1800.0)
    assert _device_times(db) == pytest.approx([500.0, 500.0, 500.0, 300.0], rel=1e-3)
    assert sum(_device_times(db)) == pytest.approx(1800.0, rel=1e-3)
    for run_id, device in zip((1, 2, 3, 4), _device_times(db), strict=True):
        assert [a.device_time_s for a in _attempts(db, run_id)] == [device]


def test_device_time_accumulates_over_attempts_and_unknown_stays_unknown(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]", max_attempts=2))
    holder = claim_one(db, "w1", run_id=2, device_group="gpu0")
    lease = claim_one(db, "w", run_id=1, device_group="gpu0")
    _elapse(db, 600.0)
    release_run(db, lease, 600.0)  # shared with run 2 throughout
    fail_run(db, claim_one(db, "w", run_id=1, device_group="gpu0"), "crash", 0.0)
    with db.session() as session:  # as schema 0002 leaves a run trained before it
        session.execute(update(Run).where(Run.id == 2).values(device_time_s=None))
    lease = claim_one(db, "w", run_id=1, device_group="gpu0")
    _elapse(db, 400.0)
    complete_run(db, holder, 1000.0)
    complete_run(db, lease, 400.0)
    run = _run(db, 1)
    assert (run.wall_time_s, run.device_time_s) == (1000.0, pytest.approx(500.0, rel=1e-3))
    assert (_run(db, 2).wall_time_s, _run(db, 2).device_time_s) == (1000.0, None)
    with pytest.raises(ValueError, match="wall time"):
        complete_run(db, claim_one(db, "w"), -1.0)


def _device(name: str, commit: str) -> dict[str, object]:
    return {"git_commit": commit, "git_dirty": False, "python_version": "3.12.3",
            "device_kind": "gpu", "device_name": name, "package_versions": {"jax": "0.11.2"}}


def test_every_claim_leaves_an_attempt_row_with_its_own_provenance_and_time(db):
    # A run trained over three device commands on two cards: each claim is a row.
    enqueue_grid(db, tiny_grid(seeds="[0]", max_attempts=2))
    first = claim_one(db, "h200-w0")
    record_provenance(db, first, _device("NVIDIA H200 x1", "aaa1111"))
    report_progress(db, first, 400, 1152, 10.0)
    (open_attempt,) = _attempts(db, 1)
    assert (open_attempt.outcome, open_attempt.ended_at, open_attempt.env_steps_start) == (
        "running", None, 0,
    )
    release_run(db, first, 6.0)
    second = claim_one(db, "h200-w1")
    report_progress(db, second, 800, 1152, 10.0)
    fail_run(db, second, "RuntimeError: boom", 4.0)
    third = claim_one(db, "h100-w0")
    record_provenance(db, third, _device("NVIDIA H100 80GB HBM3 x1", "bbb2222"))
    report_progress(db, third, 1152, 1152, 10.0)
    complete_run(db, third, 2.0)
    rows = _attempts(db, 1)
    assert [(a.number, a.worker_id, a.outcome) for a in rows] == [
        (1, "h200-w0", "released"), (2, "h200-w1", "retry"), (3, "h100-w0", "done"),
    ]
    assert [(a.env_steps_start, a.env_steps_end) for a in rows] == [(0, 400), (400, 800),
                                                                   (800, 1152)]
    assert [(a.wall_time_s, a.device_time_s) for a in rows] == [(6.0, 6.0), (4.0, 4.0),
                                                               (2.0, 2.0)]
    assert [a.device_group for a in rows] == [None] * 3  # workers that had the device alone
    assert [(a.device_name, a.git_commit) for a in rows] == [
        ("NVIDIA H200 x1", "aaa1111"), (None, None), ("NVIDIA H100 80GB HBM3 x1", "bbb2222"),
    ]
    assert all(a.ended_at >= a.started_at for a in rows)
    run = _run(db, 1)  # the run row keeps the latest attempt's provenance and the sums
    assert (run.device_name, run.attempts, run.wall_time_s) == (
        "NVIDIA H100 80GB HBM3 x1", 2, 12.0,
    )
    assert sum(a.device_time_s for a in rows) == pytest.approx(run.device_time_s)


def test_a_failed_run_and_an_expired_lease_close_their_attempts(db):
    enqueue_grid(db, tiny_grid(seeds="[0, 1]", max_attempts=1))
    fail_run(db, claim_one(db, "w", run_id=1), "bad config", 1.0, permanent=True)
    assert [a.outcome for a in _attempts(db, 1)] == ["failed"]
    stale = claim_one(db, "w1", run_id=2, lease_seconds=0.2)
    time.sleep(0.3)
    assert claim_one(db, "w2") is None  # reclaims run 2 (attempts used up: failed)
    (lost,) = _attempts(db, 2)
    assert (lost.outcome, lost.wall_time_s, lost.device_time_s) == ("lost", None, None)
    assert lost.ended_at is not None and lost.env_steps_end == 0
    with pytest.raises(LeaseLost):  # the late worker can neither write nor reopen it
        complete_run(db, stale, 1.0)
    assert [a.outcome for a in _attempts(db, 2)] == ["lost"]
    with pytest.raises(LeaseLost):
        record_provenance(db, stale, _device("cpu", "ccc3333"))
    assert _attempts(db, 2)[0].device_name is None


def test_stored_errors_never_hold_the_database_password(db):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    lease = claim_one(db, "w")
    real_url = db.engine.url.render_as_string(hide_password=False)
    fail_run(db, lease, f"OperationalError: cannot reach {real_url}", 0.0)
    assert _run(db, 1).error.endswith(f"cannot reach {db.url}")
    assert db.engine.url.password is None or db.engine.url.password not in _run(db, 1).error


def test_a_batch_claim_takes_queued_runs_of_the_leads_batch_key_and_scope(db):
    """Runs 1 mappo seed 0, 2 tasrp seed 0 (grid `a`); 3, 4 mappo seeds 1, 2 (grid `b`,
    whose seed 0 is run 1); 5 mappo noisy; 6 tasrp-no-cost; 7 happo."""
    enqueue_grid(db, tiny_grid(name="a", algorithms="[mappo, tasrp]", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="b", seeds="[0, 1, 2]"))
    enqueue_grid(db, tiny_grid(name="c", noise="[noisy]", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="d", algorithms="[tasrp-no-cost, happo]", seeds="[0]"))
    enqueue_grid(db, tiny_grid(name="e", seeds="[0]", num_envs=8))  # 8: another key
    assert [i for i, _ in queued_runs(db)] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert [i for i, _ in queued_runs(db, like=1)] == [2, 3, 4, 5, 6, 7]  # pre-filter: budget
    assert claim_one(db, "w-other", run_id=3) is not None  # another worker got seed 1 first
    ids = lambda leases: [lease.run_id for lease in leases]  # noqa: E731
    assert ids(claim_batch(db, "w", 5, experiment=experiment_id(db, "b"))) == [1, 4]
    assert _run(db, 4).worker_id == "w" and _run(db, 2).status == "queued"
    assert ids(claim_batch(db, "w", 5)) == [2, 6]  # the TASRP family: one key
    assert ids(claim_batch(db, "w", lambda lead_json: 5)) == [5]  # mappo noisy: none left
    assert ids(claim_batch(db, "w", 5)) == [7]
    assert ids(claim_batch(db, "w", 5)) == [8]
    assert claim_batch(db, "w", 3) == []
    with pytest.raises(ValueError, match="size must be >= 1"):
        claim_batch(db, "w", 0)


def test_same_batch_compares_batch_keys_of_stored_configs(db):
    enqueue_grid(db, tiny_grid(algorithms="[mappo, tasrp, tasrp-no-gate]", noise="[clean, noisy]"))
    configs = {(r.algorithm, r.noise, r.seed): r.config_json for r in _runs(db)}
    mappo, tasrp = configs[("mappo", "clean", 0)], configs[("tasrp", "clean", 0)]
    assert same_batch(mappo, configs[("mappo", "noisy", 1)])  # seed and noise are traced
    assert same_batch(tasrp, configs[("tasrp-no-gate", "noisy", 1)])  # so are the switches
    assert not same_batch(mappo, tasrp)
    assert not same_batch(mappo, "{not json") and not same_batch("{}", mappo)


def _claim_until_empty(target: str, worker: str, start, results) -> None:
    """A worker process: claim and complete until nothing is left (no job runs)."""
    database = open_database(target)
    start.wait()
    claimed = []
    while (lease := claim_one(database, worker, lease_seconds=60)) is not None:
        claimed.append(lease.run_id)
        complete_run(database, lease, 0.0)
    database.close()
    results.put((worker, claimed))


def _race(claimer, db_target: str, processes: int = 4) -> dict:
    """Start `processes` claimer processes at one signal; their results by worker id."""
    context = multiprocessing.get_context("spawn")
    start, results = context.Event(), context.Queue()
    workers = [
        context.Process(target=claimer, args=(db_target, f"p{i}", start, results))
        for i in range(processes)
    ]
    for process in workers:
        process.start()
    start.set()
    claimed = dict(results.get(timeout=120) for _ in workers)
    for process in workers:
        process.join(timeout=30)
        assert process.exitcode == 0
    return claimed


def _claim_batches_until_empty(target: str, worker: str, start, results) -> None:
    """A worker process claiming run batches of six until nothing is left."""
    database = open_database(target)
    start.wait()
    batches = []
    while leases := claim_batch(database, worker, 6, lease_seconds=60):
        batches.append([lease.run_id for lease in leases])
        for lease in leases:
            complete_run(database, lease, 0.0)
    database.close()
    results.put((worker, batches))


def test_four_processes_starting_together_claim_whole_batches_of_one_key(db, db_target):
    """MAPPO and HAPPO clean and noisy x 3 seeds: one batch key each (6 runs); TASRP and
    an ablation, clean and noisy: one key (12 runs). Every claim is 6 runs of one key, and
    no run is claimed twice."""
    from tasrp.config import batch_key, config_from_json

    algorithms = "[mappo, happo, tasrp, tasrp-no-cost]"
    enqueue_grid(db, tiny_grid(algorithms=algorithms, noise="[clean, noisy]", seeds="[0, 1, 2]"))
    with db.session(write=False) as session:
        rows = session.execute(select(Run.id, Run.config_json)).all()
    key = {run_id: batch_key(config_from_json(config)) for run_id, config in rows}
    assert len(set(key.values())) == 3
    claimed = _race(_claim_batches_until_empty, db_target)
    batches = [batch for worker_batches in claimed.values() for batch in worker_batches]
    every = [run_id for batch in batches for run_id in batch]
    assert len(every) == len(key) == 24 and sorted(every) == sorted(key)
    assert len(batches) == 4
    assert all(len(batch) == 6 and len({key[i] for i in batch}) == 1 for batch in batches)


def test_four_processes_never_claim_one_run_twice(db, db_target):
    runs = 240
    enqueue_grid(db, tiny_grid(seeds=str(list(range(runs)))))
    claimed = _race(_claim_until_empty, db_target)
    every = [run_id for ids in claimed.values() for run_id in ids]
    assert len(every) == runs and sorted(every) == list(range(1, runs + 1))
    with db.session(write=False) as session:
        rows = session.execute(select(Run.status, Run.attempts, Run.worker_id)).all()
    assert {(status, attempts) for status, attempts, _ in rows} == {("done", 1)}
    # Each run's recorded worker is the one that claimed it.
    owner = {run_id: worker for worker, ids in claimed.items() for run_id in ids}
    with db.session(write=False) as session:
        recorded = dict(session.execute(select(Run.id, Run.worker_id)).all())
    assert recorded == owner
