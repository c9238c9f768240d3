"""What the `tasrp` commands share: exit codes, option types, opening the database, output."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

if TYPE_CHECKING:
    from tasrp.store.database import Database

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
# The --db values the command opened, last one last: the error boundary names it (masked).
database_in_use: list[str] = []
show_tracebacks: list[bool] = []  # set by --debug / TASRP_DEBUG


class Executor(StrEnum):
    local = "local"
    ray = "ray"


class ExportTable(StrEnum):
    evaluations = "evaluations"
    runs = "runs"
    curves = "curves"
    attempts = "attempts"


class ExportFormat(StrEnum):
    csv = "csv"
    json = "json"


class MergePrefer(StrEnum):
    source = "source"
    target = "target"


DbOption = Annotated[
    str,
    typer.Option(
        "--db",
        envvar="TASRP_DB",
        help="Database: a SQLAlchemy URL (postgresql+psycopg://...) or a SQLite file path.",
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")]
ExperimentOption = Annotated[
    str | None, typer.Option("--experiment", "-e", help="Only this experiment (grid name).")
]
CheckpointsOption = Annotated[
    Path,
    typer.Option(
        envvar="TASRP_CHECKPOINTS",
        help="Checkpoint root; each run uses <root>/<config hash>. Share it between hosts "
        "so a retried run resumes anywhere.",
    ),
]
LeaseOption = Annotated[
    float,
    typer.Option(min=1.0, help="Lease length in seconds; a worker renews it every quarter."),
]
BATCH_HELP = (
    "Train up to N queued runs of one batch key (configs that differ only in seed, "
    "observation noise or TASRP's ablation switches) as one vmapped program, each run keeping "
    "its own checkpoint, results and outcome; 'auto': 1 on the CPU, on a GPU as many as its "
    "free memory holds, at most 21 (docs/platform.md \"Run batches\"). Helps small env counts "
    "on a big GPU, e.g. --batch 21 for the paper's TASRP family at 1,024 envs."
)
BatchOption = Annotated[str, typer.Option("--batch", metavar="N|auto", help=BATCH_HELP)]


def parse_batch(value: str) -> int | str:
    """A `--batch` value: a whole number >= 1 or 'auto'; anything else exits with
    EXIT_BAD_INPUT and a one-line error (before any database is opened)."""
    text = value.strip().lower()
    if text == "auto":
        return text
    if not (text.isascii() and text.isdigit()) or int(text) < 1:
        fail(f"--batch must be a whole number >= 1 or 'auto', got {value!r}", EXIT_BAD_INPUT)
    return int(text)


def fail(message: str, code: int = EXIT_FAILED) -> NoReturn:
    typer.echo(f"tasrp: {message}", err=True)
    raise typer.Exit(code)


def print_json(value: Any) -> None:
    typer.echo(json.dumps(value, indent=2, default=str))


def open_db(target: str, *, create: bool = False, upgrade: bool = False) -> Database:
    """Open the database; a missing file (unless `create`) is bad input, exit 2.

    Reading commands leave `upgrade` off: an old schema is refused with a hint, not migrated.
    Other problems (unreadable file, unreachable server) reach the error boundary.
    """
    from tasrp.store.database import (
        DatabaseMissingError,
        SchemaError,
        database_url,
        open_database,
        redact_url,
    )

    database_in_use.append(target)
    try:
        return open_database(target, must_exist=not create, upgrade=upgrade)
    except DatabaseMissingError as err:
        fail(f"{err} (create one with `tasrp run GRID --db {target}`)", EXIT_BAD_INPUT)
    except SchemaError as err:
        fail(f"database {redact_url(database_url(target))}: {err}")


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Route prints to stderr while importing the training stack or running Ray tasks.

    mujoco.mjx prints 'Failed to import warp' to stdout when imported, in this process or
    in a Ray task, whose output Ray forwards here; stdout must carry nothing but a
    command's own output (--json, CSV).
    """
    with contextlib.redirect_stdout(sys.stderr):
        yield


def rich_console() -> Any:
    """A rich console; 160 columns wide when writing to a file or pipe (tables stay whole)."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=160)
