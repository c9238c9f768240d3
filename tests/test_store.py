"""Results database: migrations, SQLite settings, the database clock, URL redaction."""

from __future__ import annotations

import sqlite3
import time

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

from tasrp.store.database import (
    SQLITE_BUSY_TIMEOUT_MS,
    DatabaseMissingError,
    SchemaError,
    create_database_engine,
    database_url,
    downgrade_schema,
    head_revision,
    open_database,
    redact_text,
    redact_url,
    schema_revision,
    upgrade_schema,
)
from tasrp.store.schema import Base

TABLES = {
    "experiments", "experiment_runs", "runs", "curves", "evaluations", "artifacts", "attempts",
}


def _tables(engine) -> set[str]:
    return set(inspect(engine).get_table_names()) - {"alembic_version"}


def test_the_shipped_revisions_end_at_the_attempts_device_group():
    assert head_revision() == "0004"


def test_empty_database_is_upgraded_to_head_on_open(db):
    assert schema_revision(db.engine) == head_revision()
    assert _tables(db.engine) == TABLES


def test_models_and_migrations_agree(db):
    with db.engine.connect() as connection:
        diffs = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diffs == []


def _insert_run(connection, **columns: object) -> None:
    """One runs row written with SQL, as a database at an older revision holds it: the
    columns every revision has (a clean seed-0 MAPPO run queued at time 0), then `columns`."""
    values = {
        "config_hash": "h", "config_json": "{}", "algorithm": "mappo", "scenario": "mixed",
        "noise": "clean", "seed": 0, "total_env_steps": 1152, "created_at": 0, **columns,
    }
    names = ", ".join(values)
    marks = ", ".join(f":{name}" for name in values)
    connection.execute(text(f"INSERT INTO runs ({names}) VALUES ({marks})"), values)


def test_database_of_first_revision_keeps_its_rows_through_open(db_target):
    engine = create_database_engine(database_url(db_target))
    upgrade_schema(engine, "0001")
    with engine.begin() as connection:
        _insert_run(connection, seed=4)
    engine.dispose()
    database = open_database(db_target)
    with database.session(write=False) as session:
        row = session.execute(text("SELECT seed, status, attempts, max_attempts FROM runs")).one()
    database.close()
    assert tuple(row) == (4, "queued", 0, 3)  # server defaults of the first revision


def test_device_time_is_unknown_for_runs_that_already_spent_time(db_target):
    """0002: a run with wall time before the column existed cannot say how many shared the
    device, so its device time is NULL; a run that never ran starts at 0."""
    engine = create_database_engine(database_url(db_target))
    upgrade_schema(engine, "0001")
    with engine.begin() as connection:
        for seed, wall in ((0, 0.0), (1, 793.9)):
            _insert_run(connection, config_hash=f"h{seed}", seed=seed, wall_time_s=wall)
    upgrade_schema(engine, "head")
    with engine.connect() as connection:
        rows = connection.execute(text("SELECT seed, device_time_s FROM runs ORDER BY seed"))
        assert [tuple(r) for r in rows] == [(0, 0.0), (1, None)]
    downgrade_schema(engine, "0001")
    assert "device_time_s" not in {c["name"] for c in inspect(engine).get_columns("runs")}
    engine.dispose()


def test_runs_from_before_the_attempts_table_keep_their_rows_and_get_no_attempts(db_target):
    """0003: a database at 0002 with a trained run gains an empty `attempts` table (earlier
    attempts were never recorded) and loses only that table on the way back."""
    engine = create_database_engine(database_url(db_target))
    upgrade_schema(engine, "0002")
    with engine.begin() as connection:
        _insert_run(connection, wall_time_s=793.9, device_name="NVIDIA H200 x1")
    upgrade_schema(engine, "head")
    with engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM attempts")).scalar() == 0
        run = connection.execute(text("SELECT wall_time_s, device_name FROM runs")).one()
        assert tuple(run) == (793.9, "NVIDIA H200 x1")
    downgrade_schema(engine, "0002")
    assert "attempts" not in _tables(engine)
    with engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM runs")).scalar() == 1
    engine.dispose()


def test_attempts_recorded_before_device_groups_keep_their_device_time(db_target):
    """0004: a database at 0003 with a closed attempt gains `attempts.device_group`, NULL
    for that row, whose device time stays as recorded (no backfill); the way back drops
    only the column."""
    engine = create_database_engine(database_url(db_target))
    upgrade_schema(engine, "0003")
    with engine.begin() as connection:
        _insert_run(connection, algorithm="macpo", wall_time_s=1250.0, device_time_s=416.7)
        connection.execute(
            text(
                "INSERT INTO attempts (run_id, number, worker_id, outcome, started_at, ended_at, "
                "env_steps_start, wall_time_s, device_time_s) VALUES (1, 1, 'w', 'done', 0, "
                "1250, 0, 1250.0, 416.7)"
            )
        )
    upgrade_schema(engine, "head")
    with engine.connect() as connection:
        row = connection.execute(text("SELECT device_group, device_time_s FROM attempts")).one()
        assert tuple(row) == (None, 416.7)
        assert connection.execute(text("SELECT device_time_s FROM runs")).scalar() == 416.7
    downgrade_schema(engine, "0003")
    assert "device_group" not in {c["name"] for c in inspect(engine).get_columns("attempts")}
    with engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM attempts")).scalar() == 1
    engine.dispose()


def test_downgrade_to_base_then_upgrade_from_base(db):
    downgrade_schema(db.engine, "base")
    assert _tables(db.engine) == set() and schema_revision(db.engine) is None
    upgrade_schema(db.engine, "head")
    assert _tables(db.engine) == TABLES and schema_revision(db.engine) == head_revision()


def test_unknown_revision_is_refused(db_target):
    database = open_database(db_target)
    with database.session() as session:
        session.execute(text("UPDATE alembic_version SET version_num = 'fffffffff'"))
    database.close()
    with pytest.raises(SchemaError, match="newer version"):
        open_database(db_target)


def test_behind_schema_without_upgrade_is_refused(db_target):
    engine = create_database_engine(database_url(db_target))
    with pytest.raises(SchemaError, match="tasrp db upgrade"):
        from tasrp.store.database import ensure_schema

        ensure_schema(engine, upgrade=False)
    engine.dispose()


def test_sqlite_runs_in_wal_mode_with_a_busy_timeout(tmp_path):
    database = open_database(tmp_path / "a.db")
    with database.session(write=False) as session:
        assert session.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert session.execute(text("PRAGMA busy_timeout")).scalar() == SQLITE_BUSY_TIMEOUT_MS
        assert session.execute(text("PRAGMA foreign_keys")).scalar() == 1
    database.close()
    # WAL mode is a property of the file: a plain sqlite3 connection sees it too.
    with sqlite3.connect(tmp_path / "a.db") as plain:
        assert plain.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_write_sessions_hold_the_write_lock_from_the_start(tmp_path):
    database = open_database(tmp_path / "a.db")
    other = sqlite3.connect(tmp_path / "a.db", timeout=0.05)
    with database.session() as session:  # BEGIN IMMEDIATE, even though it only reads
        session.execute(text("SELECT count(*) FROM runs"))
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
    with database.session(write=False) as session:  # deferred: readers do not block writers
        session.execute(text("SELECT count(*) FROM runs"))
        other.execute("BEGIN IMMEDIATE")
        other.execute("ROLLBACK")
    other.close()
    database.close()


def test_session_rolls_back_on_error(db):
    with pytest.raises(RuntimeError), db.session() as session:
        session.execute(
            text(
                "INSERT INTO experiments (name, spec_path, spec_yaml, created_at, updated_at) "
                "VALUES ('e', 'p', 'y', 0, 0)"
            )
        )
        raise RuntimeError("abort")
    with db.session(write=False) as session:
        assert session.execute(text("SELECT count(*) FROM experiments")).scalar() == 0


def test_database_clock_is_the_servers_epoch_seconds(db):
    before = time.time()
    now = db.now()
    after = time.time()
    # The test host and the server agree within a second (same host here).
    assert before - 1.0 <= now <= after + 1.0
    later = db.now()
    assert later >= now


def test_missing_sqlite_file_is_not_created_when_it_must_exist(tmp_path):
    with pytest.raises(DatabaseMissingError):
        open_database(tmp_path / "none.db", must_exist=True)
    assert not (tmp_path / "none.db").exists()


def test_paths_become_absolute_sqlite_urls(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert database_url("tasrp.db") == f"sqlite:///{tmp_path / 'tasrp.db'}"
    assert database_url("postgresql+psycopg://u@h/d") == "postgresql+psycopg://u@h/d"


def test_passwords_are_redacted():
    url = "postgresql+psycopg://tasrp:s3cr%40t@db.example:5432/results"
    assert redact_url(url) == "postgresql+psycopg://tasrp:***@db.example:5432/results"
    assert "s3cr" not in redact_url(url)
    message = f"could not connect with {url} (password s3cr@t)"
    assert redact_text(message, url) == (
        "could not connect with postgresql+psycopg://tasrp:***@db.example:5432/results "
        "(password ***)"
    )
    assert redact_text("nothing secret", "sqlite:///x.db") == "nothing secret"
