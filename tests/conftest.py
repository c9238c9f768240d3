"""Shared fixtures. Database ones: every case runs on SQLite, and on PostgreSQL when
TASRP_TEST_POSTGRES_URL names a server (scripts/postgres_test.sh starts one and runs them)."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from dbfixtures import POSTGRES_ENV, reset_postgres

from tasrp.store.database import Database, open_database

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param(
        "postgresql",
        id="postgresql",
        marks=pytest.mark.skipif(
            not os.environ.get(POSTGRES_ENV),
            reason=f"{POSTGRES_ENV} is not set (scripts/postgres_test.sh sets it and runs these)",
        ),
    ),
]


@pytest.fixture(params=BACKENDS)
def db_target(request: pytest.FixtureRequest, tmp_path) -> str:
    """A fresh, empty database: a SQLite file path or the PostgreSQL URL (schema reset)."""
    if request.param == "sqlite":
        return str(tmp_path / "results.db")
    url = os.environ[POSTGRES_ENV]
    reset_postgres(url)
    return url


@pytest.fixture
def db(db_target: str) -> Iterator[Database]:
    database = open_database(db_target)
    yield database
    database.close()
