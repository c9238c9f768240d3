"""`db_epoch()`: the database server's current time as seconds since 1970 UTC (a double).

Leases and heartbeats are compared on this clock, so workers on hosts whose clocks disagree
still agree on who holds a run. SQLite is embedded, so its clock is the local host's.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Double
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.sql.functions import FunctionElement


class db_epoch(FunctionElement):  # noqa: N801 - reads like the SQL function it stands for
    """Seconds since the Unix epoch on the database's clock, millisecond resolution or finer."""

    type = Double()
    inherit_cache = True
    name = "db_epoch"


@compiles(db_epoch, "sqlite")
def _sqlite_epoch(element: db_epoch, compiler: Any, **kw: Any) -> str:
    # julianday('now') is the Julian day with milliseconds; 2440587.5 is 1970-01-01T00:00Z.
    return "((julianday('now') - 2440587.5) * 86400.0)"


@compiles(db_epoch, "postgresql")
def _postgres_epoch(element: db_epoch, compiler: Any, **kw: Any) -> str:
    # clock_timestamp(), not now(): now() is frozen at the start of the transaction.
    return "CAST(EXTRACT(EPOCH FROM clock_timestamp()) AS DOUBLE PRECISION)"


@compiles(db_epoch, "mysql")
@compiles(db_epoch, "mariadb")
def _mysql_epoch(element: db_epoch, compiler: Any, **kw: Any) -> str:
    return "UNIX_TIMESTAMP(NOW(6))"


@compiles(db_epoch)
def _standard_epoch(element: db_epoch, compiler: Any, **kw: Any) -> str:
    return "CAST(EXTRACT(EPOCH FROM CURRENT_TIMESTAMP) AS DOUBLE PRECISION)"
