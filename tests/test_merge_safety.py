"""`tasrp db merge` against hostile or conflicting sources (issue 33, items 1 and 2), and the
worker's checkpoint folder built from a stored config hash. No training: the source database
is written by hand, one done run with one evaluation, one curve and one trajectory file."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from dbfixtures import tiny_grid
from entrypoint import run_tasrp

from tasrp.contract import file_sha256
from tasrp.platform.merge import MergeRefusedError, read_source
from tasrp.platform.queue import enqueue_grid
from tasrp.platform.worker import WorkerOptions, run_worker
from tasrp.store.database import open_database
from tasrp.store.schema import Artifact, Curve, Evaluation, Run

TRAJECTORY = b"trajectory bytes"


def make_source(folder: Path, curve_rows: int = 1) -> Path:
    """A device session's folder: session.db with one done run, checkpoints/<hash>/traj.npz."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "session.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    with db.session() as session:
        run = session.get(Run, 1)
        run.status, run.finished_at, run.env_steps_done = "done", 1.0, 1152
        trajectory = folder / "checkpoints" / run.config_hash / "traj.npz"
        trajectory.parent.mkdir(parents=True)
        trajectory.write_bytes(TRAJECTORY)
        session.add(
            Evaluation(
                run_id=1, scenario="random", round=0, instances=8, success_rate=0.5,
                obstacle_crash_rate=0.0, boundary_crash_rate=0.0, inter_uav_collisions=0,
                extras={},
            )
        )
        session.add_all(
            Curve(run_id=1, env_step=step, metric="reward", value=float(step))
            for step in range(curve_rows)
        )
        session.add(
            Artifact(
                run_id=1, kind="trajectory", path=str(trajectory),
                sha256=file_sha256(trajectory), size_bytes=len(TRAJECTORY), created_at=1.0,
            )
        )
    db.close()
    return path


def craft_hash(source: Path, config_hash: str) -> None:
    """Give the source's run `config_hash` (and a config JSON hashing to it where it is hex)
    and put its trajectory where the worker's layout would have it."""
    with sqlite3.connect(source) as connection:
        connection.execute("UPDATE runs SET config_hash = ?", (config_hash,))
    trajectory = source.parent / "checkpoints" / config_hash / "traj.npz"
    trajectory.parent.mkdir(parents=True, exist_ok=True)
    trajectory.write_bytes(TRAJECTORY)


def files_under(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if p.is_file()}


def merge(project: Path, source: Path, *extra: str):
    return run_tasrp(
        "db", "merge", str(source), "--into", "registry/results.db", "--source-checkpoints",
        str(source.parent / "checkpoints"), "--artifacts", "registry/artifacts", *extra,
        cwd=project,
    )


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tasrp: "), stderr[-2000:]
    return lines[0]


@pytest.fixture
def project(tmp_path) -> Path:
    folder = tmp_path / "work" / "project"
    folder.mkdir(parents=True)
    return folder


CRAFTED = [
    "../evil", "../../X", "../../../../X", "a/b", "z" * 64, "A" * 64, "0" * 63, "0" * 65, "",
]


@pytest.mark.parametrize("config_hash", CRAFTED)
def test_a_crafted_config_hash_is_refused_before_any_file_is_written(tmp_path, config_hash):
    source = make_source(tmp_path / "session")
    craft_hash(source, config_hash)
    artifacts = tmp_path / "work" / "project" / "registry" / "artifacts"
    before = files_under(tmp_path)
    with pytest.raises(MergeRefusedError, match="64 lowercase hex"):
        read_source(
            open_database(source, upgrade=False), source.parent / "checkpoints", artifacts,
            tmp_path / "work" / "project",
        )
    assert files_under(tmp_path) == before


@pytest.mark.parametrize("crafted", ["../../../X", "absolute"])
def test_merge_of_a_crafted_hash_creates_no_file_and_no_target(tmp_path, project, crafted):
    config_hash = str(tmp_path / "abs") if crafted == "absolute" else crafted
    source = make_source(tmp_path / "session")
    craft_hash(source, config_hash)
    before = files_under(tmp_path)
    result = merge(project, source)
    assert result.returncode == 2, result.stderr
    assert "is not 64 lowercase hex digits" in one_line(result.stderr)
    assert files_under(tmp_path) == before  # nothing outside, nor inside: no target database


def test_a_hex_hash_that_is_not_its_configs_sha256_is_refused(tmp_path, project):
    source = make_source(tmp_path / "session")
    craft_hash(source, "0" * 64)
    result = merge(project, source)
    assert result.returncode == 2
    assert "is not the sha256 of its config_json" in one_line(result.stderr)
    assert not (project / "registry").exists()


def test_a_destination_resolving_outside_the_artifacts_folder_is_refused(tmp_path, project):
    source = make_source(tmp_path / "session")
    with sqlite3.connect(source) as connection:
        [(config_hash,)] = connection.execute("SELECT config_hash FROM runs").fetchall()
    outside = tmp_path / "outside"
    outside.mkdir()
    (project / "registry" / "artifacts").mkdir(parents=True)
    (project / "registry" / "artifacts" / config_hash).symlink_to(outside)
    result = merge(project, source)
    assert result.returncode == 2
    assert "resolves outside" in one_line(result.stderr)
    assert list(outside.iterdir()) == [] and not (project / "registry" / "results.db").exists()


def test_an_unknown_artifact_kind_and_a_pathless_artifact_are_refused(tmp_path, project):
    source = make_source(tmp_path / "session")
    with sqlite3.connect(source) as connection:
        connection.execute("UPDATE artifacts SET kind = 'script'")
    assert merge(project, source).returncode == 2
    with sqlite3.connect(source) as connection:
        connection.execute("UPDATE artifacts SET kind = 'trajectory', path = '/x/..'")
    result = merge(project, source)
    assert result.returncode == 2 and "names no file" in one_line(result.stderr)
    assert not (project / "registry").exists()


def test_a_done_run_without_evaluations_is_refused(tmp_path, project):
    source = make_source(tmp_path / "session")
    with sqlite3.connect(source) as connection:
        connection.execute("DELETE FROM evaluations")
    result = merge(project, source)
    assert result.returncode == 2
    assert "is done but has no evaluations" in one_line(result.stderr)
    assert not (project / "registry").exists()


def test_the_same_run_with_other_results_needs_prefer(tmp_path, project):
    source = make_source(tmp_path / "session")
    assert merge(project, source).returncode == 0
    target = project / "registry" / "results.db"
    with sqlite3.connect(source) as connection:
        connection.execute("UPDATE evaluations SET success_rate = 0.75")
    digest = hashlib.sha256(target.read_bytes()).hexdigest()

    refused = merge(project, source)
    assert refused.returncode == 2
    assert "--prefer source or --prefer target" in one_line(refused.stderr)
    assert hashlib.sha256(target.read_bytes()).hexdigest() == digest

    kept = merge(project, source, "--prefer", "target")
    assert kept.returncode == 0, kept.stderr
    assert "1 kept the target's results" in kept.stdout
    with sqlite3.connect(target) as connection:
        assert connection.execute("SELECT success_rate FROM evaluations").fetchall() == [(0.5,)]

    taken = merge(project, source, "--prefer", "source")
    assert taken.returncode == 0, taken.stderr
    assert "1 run(s) merged" in taken.stdout
    with sqlite3.connect(target) as connection:
        assert connection.execute("SELECT success_rate FROM evaluations").fetchall() == [(0.75,)]
        assert connection.execute("SELECT count(*) FROM runs").fetchall() == [(1,)]
        assert connection.execute("SELECT count(*) FROM experiment_runs").fetchall() == [(1,)]


def test_an_experiment_with_another_spec_is_refused(tmp_path, project):
    source = make_source(tmp_path / "session")
    assert merge(project, source).returncode == 0
    with sqlite3.connect(source) as connection:
        connection.execute("UPDATE experiments SET spec_yaml = spec_yaml || '# edited'")
    result = merge(project, source)
    assert result.returncode == 2
    assert "has another spec" in one_line(result.stderr)


def corrupt_table(path: Path, table: str) -> None:
    """Overwrite the root page of `table` with garbage (the file stays a SQLite file)."""
    with sqlite3.connect(path) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        [(page_size,)] = connection.execute("PRAGMA page_size").fetchall()
        [(root,)] = connection.execute(
            "SELECT rootpage FROM sqlite_master WHERE name = ?", (table,)
        ).fetchall()
    with path.open("r+b") as handle:
        handle.seek((root - 1) * page_size)
        handle.write(b"\xa5" * page_size)


@pytest.mark.parametrize("table", ["curves", "evaluations"])
def test_a_source_with_corrupt_pages_is_one_line_and_the_target_untouched(
    tmp_path, project, table
):
    source = make_source(tmp_path / "session", curve_rows=2000)
    corrupt_table(source, table)
    result = merge(project, source)
    assert result.returncode == 1
    assert "cannot read the source database" in one_line(result.stderr)
    assert not (project / "registry").exists()


def test_the_worker_makes_no_checkpoint_folder_from_a_crafted_hash(tmp_path):
    db = open_database(tmp_path / "queue.db")
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    with db.session() as session:
        session.get(Run, 1).config_hash = "../../evil"
    executed = []
    options = WorkerOptions(
        db=str(tmp_path / "queue.db"), worker_id="w", checkpoints=tmp_path / "a" / "ckpt",
        poll_seconds=0.1, capture_device=False, max_runs=1,
    )
    run_worker(
        options,
        execute_batch=lambda configs, contexts, on_outcome=None: executed.extend(configs) or [],
    )
    with db.session(write=False) as session:
        run = session.get(Run, 1)
        assert (run.status, executed) == ("failed", [])
        assert "is not 64 lowercase hex digits" in run.error
    db.close()
    assert not (tmp_path / "evil").exists() and not (tmp_path / "a").exists()
