"""Shared fixtures. Database ones: every case runs on SQLite, and on PostgreSQL when
TASRP_TEST_POSTGRES_URL names a server (scripts/postgres_test.sh starts one and runs them)."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from dbfixtures import POSTGRES_ENV, reset_postgres
from entrypoint import SMOKE_GRID, run_tasrp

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


class SmokeRun:
    """The smoke grid run once per test session through the real `tasrp run` entry point."""

    def __init__(self, workdir, completed) -> None:
        self.workdir = workdir
        self.db = str(workdir / "results.db")
        self.completed = completed


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> SmokeRun:
    """`tasrp run experiments/smoke.yaml --db results.db --workers 1 --json` in a fresh folder.

    Training and evaluating the smoke grid is the slowest thing the suite does (minutes of
    MJX compiles on 2 cores), so the platform and report end-to-end tests share one run.
    One worker: its two runs share the env's reset and evaluation programs, which a second
    worker compiled at the same time, before either was in the compile cache (the same
    results for less CPU time: docs/BENCHMARKS.md `smoke_grid_workers_cpu`).
    """
    workdir = tmp_path_factory.mktemp("smoke-grid")
    completed = run_tasrp(
        "run", str(SMOKE_GRID), "--db", "results.db", "--workers", "1", "--json",
        cwd=workdir, timeout=1800,
    )
    return SmokeRun(workdir, completed)


def _shared_scope_group(item: pytest.Item) -> str | None:
    """The pytest-xdist group a test must share with others, or None to spread it freely.

    Tests of the session-scoped smoke run form one group, so the smoke grid trains once.
    Tests that use a module-scoped fixture form one group per module: spread over two
    workers, neighbouring tests of one module start together and both workers build the
    fixture, compiling the same programs at once, before either is in the compile cache.
    Modules whose tests share programs through a per-process cache (tests/envsetup.py, a
    functools.cache) name their group themselves (`pytestmark = pytest.mark.xdist_group`),
    and keep it: xdist joins the names of every group mark an item has.
    """
    fixturenames = getattr(item, "fixturenames", ())
    named = item.get_closest_marker("xdist_group") is not None
    if "smoke_run" in fixturenames:
        if named:
            raise pytest.UsageError(f"{item.nodeid}: its module names an xdist group, so the "
                                    "smoke run would train again in that group")
        return "smoke_run"
    if named:
        return None
    info = getattr(item, "_fixtureinfo", None)
    definitions = info.name2fixturedefs.values() if info is not None else ()
    if any(d.scope == "module" for defs in definitions for d in defs):
        return item.module.__name__
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (`make test` runs `-n 2 --dist loadgroup`): group the tests that
    share a session or module fixture (`_shared_scope_group`), and put the `slow` tests
    first. xdist hands out groups by their number of tests and keeps collection order among
    units of one size, so the sort puts the slow ungrouped tests ahead of the quick ones:
    the quick ones fill in at the end instead of a long one running alone there."""
    for item in items:
        group = _shared_scope_group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable
