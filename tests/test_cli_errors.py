"""What the user sees when the environment fails (issue 33, items 5 and 6): one line on
stderr naming the database (password masked), what went wrong and what to do; exit 1 for
environment problems, 2 for bad input; the traceback only with --debug; reading commands
never migrate. Through the real `tasrp` entry point."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from entrypoint import SMOKE_GRID, run_tasrp

from tasrp.store.database import create_database_engine, schema_revision, upgrade_schema

PASSWORD = "s3cret-pw"


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tasrp: "), stderr[-3000:]
    assert "Traceback" not in stderr and PASSWORD not in stderr
    return lines[0]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def queued(tmp_path) -> Path:
    """A database with the smoke grid queued."""
    result = run_tasrp("run", str(SMOKE_GRID), "--queue-only", "--db", "q.db", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return tmp_path / "q.db"


@pytest.mark.parametrize(
    "command", [("db", "current"), ("status",), ("export", "runs"), ("runs", "list")]
)
def test_a_file_that_is_not_sqlite_is_one_line(tmp_path, command):
    (tmp_path / "notes.db").write_text("not a database, just notes\n" * 200)
    result = run_tasrp(*command, "--db", "notes.db", cwd=tmp_path)
    assert result.returncode == 1
    line = one_line(result.stderr)
    assert "database notes.db: file is not a database" in line and "point --db" in line


def test_an_unreachable_server_is_one_line_with_the_password_masked(tmp_path):
    url = f"postgresql+psycopg://tasrp:{PASSWORD}@127.0.0.1:1/tasrp"
    result = run_tasrp("db", "current", "--db", url, cwd=tmp_path)
    assert result.returncode == 1
    assert "postgresql+psycopg://tasrp:***@127.0.0.1:1/tasrp" in one_line(result.stderr)


def test_a_malformed_port_is_bad_input_with_the_password_masked(tmp_path):
    url = f"postgresql+psycopg://tasrp:{PASSWORD}@db-host:port/tasrp"
    for command in (("db", "current"), ("status",)):
        result = run_tasrp(*command, "--db", url, cwd=tmp_path)
        assert result.returncode == 2
        line = one_line(result.stderr)
        assert "tasrp:***@db-host:port/tasrp is not a database URL" in line


def test_queuing_into_a_read_only_database_is_one_line(queued, tmp_path):
    read_only = f"sqlite:///file:{queued}?mode=ro&uri=true"
    edited = tmp_path / "edited.yaml"
    edited.write_text(SMOKE_GRID.read_text().replace("seed: [0]", "seed: [0, 1]"))
    before = sha256(queued)
    result = run_tasrp("run", str(edited), "--queue-only", "--db", read_only, cwd=tmp_path)
    assert result.returncode == 1
    assert "attempt to write a readonly database; make the file" in one_line(result.stderr)
    assert sha256(queued) == before


def test_a_database_under_a_folder_that_cannot_be_made_is_one_line(tmp_path):
    (tmp_path / "plain-file").write_text("")
    db = str(tmp_path / "plain-file" / "sub" / "x.db")
    result = run_tasrp("run", str(SMOKE_GRID), "--queue-only", "--db", db, cwd=tmp_path)
    assert result.returncode == 1
    line = one_line(result.stderr)
    assert f"database {db}: " in line and "Not a directory" in line


def test_export_of_a_database_with_corrupt_pages_is_one_line(queued, tmp_path):
    with sqlite3.connect(queued) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        [(page_size,)] = connection.execute("PRAGMA page_size").fetchall()
        [(root,)] = connection.execute(
            "SELECT rootpage FROM sqlite_master WHERE name = 'runs'"
        ).fetchall()
    with queued.open("r+b") as handle:
        handle.seek((root - 1) * page_size)
        handle.write(b"\xa5" * page_size)
    result = run_tasrp("export", "runs", "--include-unfinished", "--db", "q.db", cwd=tmp_path)
    assert result.returncode == 1
    assert "malformed; the file is corrupt: restore it from a copy" in one_line(result.stderr)


def test_debug_shows_the_traceback(tmp_path):
    (tmp_path / "notes.db").write_text("not a database\n" * 200)
    result = run_tasrp("--debug", "db", "current", "--db", "notes.db", cwd=tmp_path)
    assert result.returncode == 1
    assert "Traceback" in result.stderr and "file is not a database" in result.stderr


def test_reading_commands_refuse_an_old_schema_and_change_nothing(tmp_path):
    path = tmp_path / "old.db"
    engine = create_database_engine(f"sqlite:///{path}")
    upgrade_schema(engine, "0002")
    engine.dispose()
    before = sha256(path)
    for command in (("status",), ("runs", "list"), ("export", "runs")):
        result = run_tasrp(*command, "--db", "old.db", cwd=tmp_path)
        assert result.returncode == 1
        assert "behind '0004': run `tasrp db upgrade`" in one_line(result.stderr)
    assert sha256(path) == before
    engine = create_database_engine(f"sqlite:///{path}")
    assert schema_revision(engine) == "0002"
    engine.dispose()
    assert run_tasrp("db", "upgrade", "--db", "old.db", cwd=tmp_path).returncode == 0
    assert run_tasrp("status", "--db", "old.db", cwd=tmp_path).returncode == 0
