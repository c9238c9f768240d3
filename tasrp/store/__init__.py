"""The results database: schema (schema.py), migrations, engines and sessions (database.py)."""

from tasrp.store.database import (
    DEFAULT_DATABASE,
    Database,
    DatabaseMissingError,
    SchemaError,
    database_url,
    open_database,
    redact_text,
    redact_url,
)

__all__ = [
    "DEFAULT_DATABASE",
    "Database",
    "DatabaseMissingError",
    "SchemaError",
    "database_url",
    "open_database",
    "redact_text",
    "redact_url",
]
