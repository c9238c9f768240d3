"""Alembic environment for the tasrp results database.

tasrp runs migrations programmatically (`tasrp.store.database.upgrade_schema`) and hands
over an open connection in `config.attributes["connection"]`. For developer use from a
shell (`alembic -c tasrp/store/alembic.ini revision --autogenerate -m ...`) the URL comes
from the TASRP_DB environment variable (a URL or a SQLite file path).
"""

from __future__ import annotations

import os

from alembic import context
from sqlalchemy import Connection

from tasrp.store.database import create_database_engine, database_url
from tasrp.store.schema import Base

config = context.config


def _run(connection: Connection) -> None:
    # Batch mode lets later revisions ALTER tables on SQLite (copy-and-move).
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        render_as_batch=True,
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def _main() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    url = database_url(os.environ.get("TASRP_DB", "tasrp.db"))
    if context.is_offline_mode():
        context.configure(url=url, target_metadata=Base.metadata, literal_binds=True)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = create_database_engine(url)
    try:
        with engine.begin() as connection:
            _run(connection)
    finally:
        engine.dispose()


_main()
