"""The state packed between device commands (scripts/device_state.py) when it is larger than
one returned file may be: written in parts, joined here, unpacked to the same files."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

from devicestate import device_state
from entrypoint import ROOT


def _work(tmp_path: Path) -> tuple[Path, bytes]:
    """A work folder: a database with one running run and its 5,000-byte checkpoint."""
    work = tmp_path / "work"
    run = work / "checkpoints" / ("a" * 64)
    run.mkdir(parents=True)
    with sqlite3.connect(work / "tasrp.db") as connection:
        connection.execute("CREATE TABLE runs (config_hash TEXT, status TEXT)")
        connection.execute("INSERT INTO runs VALUES (?, 'running')", ("a" * 64,))
    checkpoint = os.urandom(5000)  # random bytes: gzip cannot shrink them under one part
    (run / "latest.msgpack").write_bytes(checkpoint)
    return work, checkpoint


def test_a_large_state_is_written_in_parts_that_join_and_unpack_to_the_same_files(tmp_path):
    work, checkpoint = _work(tmp_path)
    archive = tmp_path / "out" / "state-grid.tar.gz"
    device_state.pack(work, archive, part_bytes=2000)
    parts = device_state.part_paths(archive)
    assert not archive.exists()
    assert [p.name for p in parts][:2] == ["state-grid.tar.gz.part00", "state-grid.tar.gz.part01"]
    assert len(parts) >= 3 and all(p.stat().st_size <= 2000 for p in parts)

    joined = tmp_path / "state" / "state.tar.gz"
    assert device_state.join(archive, joined) == sum(p.stat().st_size for p in parts)
    device_state.unpack(joined, tmp_path / "again")
    restored = tmp_path / "again" / "checkpoints" / ("a" * 64) / "latest.msgpack"
    assert restored.read_bytes() == checkpoint


def test_a_small_state_stays_one_file_and_a_new_pack_drops_the_old_parts(tmp_path):
    work, _ = _work(tmp_path)
    archive = tmp_path / "out" / "state-grid.tar.gz"
    device_state.pack(work, archive, part_bytes=2000)
    assert device_state.part_paths(archive)
    device_state.pack(work, archive)  # default part size: one file
    assert archive.is_file() and device_state.part_paths(archive) == []
    copy = tmp_path / "copy.tar.gz"
    assert device_state.join(archive, copy) == archive.stat().st_size


def test_join_names_what_is_missing(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts/device_state.py"), "join",
         str(tmp_path / "state-x.tar.gz"), str(tmp_path / "y.tar.gz")],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode != 0
    assert "state-x.tar.gz.part00" in done.stderr


def test_a_pack_keeps_what_resumes_a_run_and_drops_every_env_state(tmp_path):
    from tasrp.training.job import CHECKPOINT_NAME, ENVS_NAME, POLICY_NAME

    assert (device_state.FINAL_STATE, device_state.ENV_STATE) == (CHECKPOINT_NAME, ENVS_NAME)
    work, _ = _work(tmp_path)  # run a...: running
    running = work / "checkpoints" / ("a" * 64)
    (running / ENVS_NAME).write_bytes(b"env state of a")
    finished = work / "checkpoints" / ("b" * 64)
    finished.mkdir()
    for name in (CHECKPOINT_NAME, POLICY_NAME, "trajectory-gate.npz"):
        (finished / name).write_bytes(name.encode())
    with sqlite3.connect(work / "tasrp.db") as connection:
        connection.execute("INSERT INTO runs VALUES (?, 'done')", ("b" * 64,))
    members = device_state.pack(work, tmp_path / "state.tar.gz")
    assert sorted(members) == [
        f"checkpoints/{'a' * 64}/{CHECKPOINT_NAME}",
        f"checkpoints/{'b' * 64}/{POLICY_NAME}",
        f"checkpoints/{'b' * 64}/trajectory-gate.npz",
        "tasrp.db",
    ]


def test_prune_drops_only_the_files_of_runs_done_in_the_merged_database(tmp_path):
    from tasrp.training.job import POLICY_NAME

    work, checkpoint = _work(tmp_path)  # run a...: running in the state
    for letter in "bc":  # done in the state; only b has been merged
        finished = work / "checkpoints" / (letter * 64)
        finished.mkdir()
        (finished / POLICY_NAME).write_bytes(letter.encode())
    with sqlite3.connect(work / "tasrp.db") as connection:
        connection.executemany("INSERT INTO runs VALUES (?, 'done')", [("b" * 64,), ("c" * 64,)])
    merged = tmp_path / "results.db"
    with sqlite3.connect(merged) as connection:
        connection.execute("CREATE TABLE runs (config_hash TEXT, status TEXT)")
        # a is done there too (another state's run): the state's own running copy stays
        connection.executemany("INSERT INTO runs VALUES (?, 'done')", [("a" * 64,), ("b" * 64,)])
    archive = tmp_path / "state.tar.gz"
    device_state.pack(work, archive)

    dropped = device_state.prune(archive, merged)
    assert dropped == [f"checkpoints/{'b' * 64}/{POLICY_NAME}"]
    device_state.unpack(archive, tmp_path / "again")
    again = tmp_path / "again"
    assert (again / "checkpoints" / ("a" * 64) / "latest.msgpack").read_bytes() == checkpoint
    assert (again / "checkpoints" / ("c" * 64) / POLICY_NAME).read_bytes() == b"c"
    assert not (again / "checkpoints" / ("b" * 64)).exists()
    with sqlite3.connect(again / "tasrp.db") as connection:  # the rows stay
        assert connection.execute("SELECT count(*) FROM runs").fetchone() == (3,)
    before = (archive.read_bytes(), archive.stat().st_mtime_ns)
    assert device_state.prune(archive, merged) == []  # pruning twice changes nothing
    assert (archive.read_bytes(), archive.stat().st_mtime_ns) == before  # not even rewritten


def test_prune_names_a_missing_database(tmp_path):
    work, _ = _work(tmp_path)
    device_state.pack(work, tmp_path / "state.tar.gz")
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts/device_state.py"), "prune",
         str(tmp_path / "state.tar.gz"), str(tmp_path / "nowhere.db")],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode != 0 and "no database at" in done.stderr
