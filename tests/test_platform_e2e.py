"""The platform with the real job (tasrp.training.job.execute_batch) on the smoke grid, CPU.

- `tasrp run` -> `tasrp status` -> `tasrp export` through the entry point; running the grid
  again redoes nothing.
- A worker killed with SIGKILL once training is checkpointed: its lease expires on the
  database clock, a second worker takes the run over, resumes from the checkpoint (the
  checkpoint file is not rewritten: no training is repeated) and completes it; every
  result table holds exactly one row per natural key.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from entrypoint import SMOKE_GRID, TASRP, cli_env, run_tasrp
from sqlalchemy import func, select

from tasrp.store.database import open_database
from tasrp.store.schema import Artifact, Curve, Evaluation, Run

SCENARIOS = ("random", "blocking", "gate")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not TASRP.exists(), reason="run `.venv/bin/pip install -e . --no-deps`"),
]


def _tasrp(*args: str, cwd: Path, timeout: float = 1200) -> subprocess.CompletedProcess[str]:
    return run_tasrp(*args, cwd=cwd, timeout=timeout)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_run_status_export_on_the_smoke_grid(smoke_run):
    tmp_path, done = smoke_run.workdir, smoke_run.completed
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert (report["added"], report["counts"]) == (
        2,
        {"queued": 0, "running": 0, "done": 2, "failed": 0},
    )

    status = json.loads(_tasrp("status", "--db", "results.db", "--json", cwd=tmp_path).stdout)
    assert status["experiments"]["smoke"]["done"] == 2
    runs = {r["algorithm"]: r for r in status["runs"]}
    assert sorted(runs) == ["mappo", "tasrp"]
    assert all(r["env_steps_done"] == r["total_env_steps"] == 1152 for r in runs.values())
    assert all(r["attempts"] == 1 and r["steps_per_second"] > 0 for r in runs.values())

    exported = _tasrp(
        "export", "evaluations", "--db", "results.db", "--format", "json", cwd=tmp_path
    )
    rows = json.loads(exported.stdout)
    cells = sorted((r["algorithm"], r["scenario"], r["round"]) for r in rows)
    assert cells == sorted((a, s, k) for a in runs for s in SCENARIOS for k in (0, 1))
    for row in rows:
        assert row["instances"] == 8
        for rate in ("success_rate", "obstacle_crash_rate", "boundary_crash_rate"):
            assert 0.0 <= row[rate] <= 1.0
        assert row["inter_uav_collisions"] >= 0
    curves = json.loads(
        _tasrp("export", "curves", "--db", "results.db", "--format", "json", cwd=tmp_path).stdout
    )
    assert {c["algorithm"] for c in curves} == {"mappo", "tasrp"}
    assert max(c["env_step"] for c in curves) == 1152

    details = json.loads(
        _tasrp("runs", "show", "1", "--db", "results.db", "--json", cwd=tmp_path).stdout
    )
    assert details["device_kind"] == "cpu" and details["git_commit"]
    assert "jax" in details["package_versions"]
    assert {a["kind"] for a in details["artifacts"]} == {"checkpoint", "policy", "trajectory"}

    again = _tasrp("run", str(SMOKE_GRID), "--db", "results.db", "--json", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads(again.stdout)["added"] == 0
    rerun = json.loads(_tasrp("status", "--db", "results.db", "--json", cwd=tmp_path).stdout)
    assert [(r["attempts"], r["wall_time_s"]) for r in rerun["runs"]] == [
        (r["attempts"], r["wall_time_s"]) for r in status["runs"]
    ]  # finished runs are never redone


def _worker(tmp_path: Path, name: str) -> subprocess.Popen[bytes]:
    log = (tmp_path / f"{name}.log").open("wb")
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tasrp.cli",
            "worker",
            "--db",
            "results.db",
            "--worker-id",
            name,
            "--lease-seconds",
            "4",
            "--poll-seconds",
            "0.5",
            "--checkpoints",
            "ckpt",
        ],
        cwd=tmp_path,
        env=cli_env(),
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def test_sigkilled_worker_is_replaced_and_the_run_resumes_from_its_checkpoint(tmp_path):
    grid = (
        SMOKE_GRID.read_text()
        .replace("[mappo, tasrp]", "[mappo]")
        .replace("max_attempts: 2", "max_attempts: 3")
    )
    (tmp_path / "grid.yaml").write_text(grid)
    queued = _tasrp("run", "grid.yaml", "--db", "results.db", "--queue-only", cwd=tmp_path)
    assert queued.returncode == 0, queued.stderr
    db = open_database(tmp_path / "results.db")

    def run() -> Run:
        with db.session(write=False) as session:
            return session.scalars(select(Run)).one()

    victim = _worker(tmp_path, "victim")
    deadline = time.monotonic() + 900
    # Training is complete and checkpointed once progress reaches the budget; the
    # evaluation comes next. Kill the worker in between.
    while not (run().status == "running" and run().env_steps_done == run().total_env_steps):
        assert victim.poll() is None, (tmp_path / "victim.log").read_text()[-3000:]
        assert run().status != "done", "the run finished before the worker could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    killed = run()
    assert (killed.status, killed.worker_id, killed.attempts) == ("running", "victim", 1)
    checkpoint = tmp_path / "ckpt" / killed.config_hash / "latest.msgpack"
    saved = (_sha256(checkpoint), checkpoint.stat().st_mtime_ns)
    with db.session(write=False) as session:
        curves_before = session.execute(
            select(Curve.env_step, Curve.metric, Curve.value).order_by(Curve.metric, Curve.env_step)
        ).all()

    rescuer = _worker(tmp_path, "rescuer")
    assert rescuer.wait(timeout=900) == 0, (tmp_path / "rescuer.log").read_text()[-3000:]
    final = run()
    assert (final.status, final.worker_id, final.attempts, final.error) == (
        "done",
        "rescuer",
        2,
        None,
    )
    # Resumed, not retrained: the final checkpoint was loaded and never written again.
    assert (_sha256(checkpoint), checkpoint.stat().st_mtime_ns) == saved
    with db.session(write=False) as session:
        curves_after = session.execute(
            select(Curve.env_step, Curve.metric, Curve.value).order_by(Curve.metric, Curve.env_step)
        ).all()
        evaluations = session.execute(
            select(Evaluation.scenario, Evaluation.round, func.count()).group_by(
                Evaluation.scenario, Evaluation.round
            )
        ).all()
        artifacts = session.execute(
            select(Artifact.kind, Artifact.path, Artifact.sha256).order_by(Artifact.path)
        ).all()
    db.close()
    assert curves_after == curves_before and len(curves_after) > 0
    assert {step for step, _, _ in curves_after} <= set(range(384, 1153, 384))
    assert sorted((s, k, n) for s, k, n in evaluations) == sorted(
        (s, k, 1) for s in SCENARIOS for k in (0, 1)
    )
    kinds = [kind for kind, _, _ in artifacts]
    assert kinds.count("checkpoint") == 1 and kinds.count("trajectory") == len(SCENARIOS)
    assert kinds.count("policy") == 1
    stored_checkpoint = next(sha for kind, _, sha in artifacts if kind == "checkpoint")
    assert stored_checkpoint == saved[0]
