"""Merging a device session's database into the committed one, and the state packed between
device commands (scripts/device_state.py), on the session's real smoke-grid run."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import tarfile
from pathlib import Path

import pytest
from devicestate import device_state
from entrypoint import ROOT, TASRP, run_tasrp

from tasrp.report.data import load_report_data

pytestmark = pytest.mark.slow


def tasrp(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(TASRP), *args], cwd=cwd, capture_output=True, text=True, timeout=300,
        env={"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"},
    )


def counts(db: Path, table: str) -> dict[str, int]:
    """Rows of `table` per run config hash."""
    with sqlite3.connect(db) as connection:
        rows = connection.execute(
            f"SELECT r.config_hash, count(t.id) FROM runs r JOIN {table} t ON t.run_id = r.id "
            "GROUP BY r.config_hash"
        ).fetchall()
    return dict(rows)


@pytest.fixture
def source(smoke_run, tmp_path) -> Path:
    """A copy of the smoke grid's folder (database and checkpoints), as a device leaves it."""
    assert smoke_run.completed.returncode == 0, smoke_run.completed.stderr[-3000:]
    copy = tmp_path / "session"
    shutil.copytree(smoke_run.workdir, copy, ignore=shutil.ignore_patterns("runs"))
    return copy


def test_merge_copies_done_runs_with_their_results_once(source, tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    args = ("db", "merge", str(source / "results.db"), "--into", "registry/results.db",
            "--source-checkpoints", str(source / "checkpoints"), "--artifacts",
            "registry/artifacts")
    first = tasrp(*args, cwd=project)
    assert first.returncode == 0, first.stderr
    assert "2 run(s) merged" in first.stdout and "0 not done" in first.stdout
    target = project / "registry" / "results.db"
    for table in ("evaluations", "curves", "attempts"):
        assert counts(target, table) == counts(source / "results.db", table)
        assert all(n > 0 for n in counts(target, table).values())
    with sqlite3.connect(target) as connection:
        paths = [row[0] for row in connection.execute("SELECT path FROM artifacts")]
        # the worker's attempt carried its provenance through the merge
        attempts = connection.execute(
            "SELECT outcome, device_kind, wall_time_s > 0 FROM attempts"
        ).fetchall()
        members = connection.execute(
            "SELECT e.name, count(*) FROM experiment_runs m JOIN experiments e "
            "ON e.id = m.experiment_id GROUP BY e.name"
        ).fetchall()
    assert members == [("smoke", 2)]
    assert attempts == [("done", "cpu", 1)] * 2
    assert len(paths) == 8 and all(p.startswith("registry/artifacts/") for p in paths)
    policies = sorted(project / p for p in paths if p.endswith("/policy.msgpack"))
    assert [p.parent.name for p in policies] == sorted(counts(target, "evaluations"))
    for policy in policies:
        assert policy.read_bytes() == (source / "checkpoints" / policy.parent.name /
                                       "policy.msgpack").read_bytes()
    report = load_report_data(f"sqlite:///{target}", artifact_root=project)
    assert len(report.trajectories) == 6 and not report.trajectory_problems
    # the merged run's policy, found by its relative path, re-evaluates to its record
    # (the suite's environment: its XLA flags are those the smoke run was evaluated under;
    # the recorded protocol's programs are the smoke run's, in the suite's compile cache)
    evaluated = run_tasrp("evaluate", "1", "--db", "registry/results.db", "--json",
                          cwd=project, timeout=900)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    result = json.loads(evaluated.stdout)
    assert Path(result["policy"]).resolve() in {p.resolve() for p in policies}
    assert [r["comparison"] for r in result["rows"]] == ["equal"] * 6

    again = tasrp(*args, cwd=project)
    assert again.returncode == 0, again.stderr
    assert "0 run(s) merged" in again.stdout and "2 already there" in again.stdout
    assert counts(target, "evaluations") == counts(source / "results.db", "evaluations")


def test_a_queued_run_replaced_by_its_finished_copy_stays_in_its_grids(source, tmp_path):
    """The target queued the smoke runs under another grid (paper-main queues TASRP's runs,
    paper-noise trains them): the finished runs join both grids, once each. A run already
    done in the target joins a grid the source added later."""
    project = tmp_path / "project"
    project.mkdir()
    smoke = (ROOT / "experiments/smoke.yaml").read_text()
    for name, folder in (("smoke-other", project), ("smoke-third", source)):
        (folder / f"{name}.yaml").write_text(smoke.replace("name: smoke\n", f"name: {name}\n"))
    queued = tasrp("run", "smoke-other.yaml", "--db", "t.db", "--queue-only", cwd=project)
    assert queued.returncode == 0, queued.stderr
    args = ("db", "merge", str(source / "results.db"), "--into", "t.db",
            "--source-checkpoints", str(source / "checkpoints"), "--artifacts", "artifacts")

    def members() -> list[tuple[str, str, int]]:
        with sqlite3.connect(project / "t.db") as connection:
            assert connection.execute("SELECT count(*) FROM runs").fetchone()[0] == 2
            return connection.execute(
                "SELECT e.name, r.status, count(*) FROM experiment_runs m "
                "JOIN experiments e ON e.id = m.experiment_id JOIN runs r ON r.id = m.run_id "
                "GROUP BY e.name, r.status ORDER BY e.name"
            ).fetchall()

    merged = tasrp(*args, cwd=project)
    assert merged.returncode == 0, merged.stderr
    assert "2 run(s) merged" in merged.stdout
    assert members() == [("smoke", "done", 2), ("smoke-other", "done", 2)]
    third = tasrp("run", "smoke-third.yaml", "--db", "results.db", "--queue-only", cwd=source)
    assert third.returncode == 0, third.stderr
    again = tasrp(*args, cwd=project)
    assert again.returncode == 0, again.stderr
    assert "0 run(s) merged" in again.stdout and "2 already there" in again.stdout
    assert members() == [("smoke", "done", 2), ("smoke-other", "done", 2),
                         ("smoke-third", "done", 2)]


def test_merge_leaves_unfinished_runs_behind(source, tmp_path):
    queued = tasrp("run", str(ROOT / "experiments/quickstart.yaml"), "--db", "results.db",
                   "--queue-only", cwd=source)
    assert queued.returncode == 0, queued.stderr
    outside = tasrp("db", "merge", "results.db", "--into", str(tmp_path / "t.db"),
                    "--artifacts", str(tmp_path / "a"), cwd=source)
    assert outside.returncode != 0 and "not inside" in outside.stderr
    assert not (tmp_path / "a").exists()
    merged = tasrp("db", "merge", "results.db", "--into", str(tmp_path / "t.db"),
                   "--artifacts", "merged", "--json", cwd=source)
    assert merged.returncode == 0, merged.stderr
    with sqlite3.connect(source / "results.db") as connection:
        not_done = connection.execute("SELECT count(*) FROM runs WHERE status != 'done'").fetchone()
    assert not_done[0] > 0 and f'"not_done": {not_done[0]}' in merged.stdout
    assert '"merged": 2' in merged.stdout


def test_merge_names_a_missing_trajectory_and_writes_nothing(source, tmp_path):
    victim = next((source / "checkpoints").glob("*/trajectory-gate.npz"))
    victim.unlink()
    target = tmp_path / "t.db"
    failed = tasrp("db", "merge", "results.db", "--into", str(target), "--artifacts",
                   "merged", cwd=source)
    assert failed.returncode == 1
    assert victim.parent.name[:12] in failed.stderr and "missing" in failed.stderr
    assert not target.exists() and not (source / "merged").exists()  # the source is checked first


def test_device_state_round_trip_keeps_resumable_state_and_drops_final_states(source, tmp_path):
    (source / "tasrp.db").write_bytes((source / "results.db").read_bytes())
    unfinished = source / "checkpoints" / ("f" * 64)
    unfinished.mkdir()
    (unfinished / "latest.msgpack").write_bytes(b"resume me")
    archive = tmp_path / "out" / "state.tar.gz"
    members = device_state.pack(source, archive)
    with tarfile.open(archive) as tar:
        names = set(tar.getnames())
    assert names == set(members)
    assert f"checkpoints/{'f' * 64}/latest.msgpack" in names
    done_finals = [n for n in names if n.endswith("latest.msgpack") and "f" * 64 not in n]
    assert done_finals == []
    assert sum(n.endswith(".npz") for n in names) == 6 and "tasrp.db" in names
    assert sum(n.endswith("/policy.msgpack") for n in names) == 2  # what re-evaluates them

    work = tmp_path / "work"
    device_state.unpack(archive, work)
    assert (work / "checkpoints" / ("f" * 64) / "latest.msgpack").read_bytes() == b"resume me"
    with sqlite3.connect(work / "tasrp.db") as connection:
        done = connection.execute("SELECT count(*) FROM runs WHERE status = 'done'").fetchone()
    assert done == (2,)


def test_a_pruned_state_merges_again_where_its_runs_are_done_and_nowhere_else(source, tmp_path):
    (source / "tasrp.db").write_bytes((source / "results.db").read_bytes())
    archive = tmp_path / "state.tar.gz"
    device_state.pack(source, archive)
    project = tmp_path / "project"
    (project / "registry").mkdir(parents=True)
    first = tmp_path / "first"
    device_state.unpack(archive, first)
    args = ("db", "merge", str(first / "tasrp.db"), "--source-checkpoints",
            str(first / "checkpoints"), "--artifacts", "registry/artifacts")
    assert tasrp(*args, "--into", "registry/results.db", cwd=project).returncode == 0

    dropped = device_state.prune(archive, project / "registry" / "results.db")
    assert len(dropped) == 8  # both runs' policy and three trajectories
    pruned = tmp_path / "pruned"
    device_state.unpack(archive, pruned)
    args = ("db", "merge", str(pruned / "tasrp.db"), "--source-checkpoints",
            str(pruned / "checkpoints"), "--artifacts", "registry/artifacts")
    again = tasrp(*args, "--into", "registry/results.db", cwd=project)
    assert again.returncode == 0, again.stderr
    assert "0 run(s) merged" in again.stdout and "2 already there" in again.stdout
    elsewhere = tasrp(*args, "--into", "registry/other.db", cwd=project)
    assert elsewhere.returncode == 1 and "is missing" in elsewhere.stderr
    assert not (project / "registry" / "other.db").exists()
    empty = tasrp("db", "upgrade", "--db", "registry/empty.db", cwd=project)
    assert empty.returncode == 0, empty.stderr
    into_empty = tasrp(*args, "--into", "registry/empty.db", cwd=project)
    assert into_empty.returncode == 1 and "not done in" in into_empty.stderr
