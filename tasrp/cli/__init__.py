"""The `tasrp` command line: queue grids, run workers, watch progress, read results.

Exit codes: 0 success; 1 the work did not finish (failed runs, a database
error); 2 bad input (a grid spec, an option, an unknown experiment or run), with nothing
queued and the database untouched. Heavy modules (jax, SQLAlchemy engines, rich tables)
are imported inside the commands so that `tasrp --help` stays fast.

Every error reaches the user as one line on stderr (`TasrpApp.__call__`, the one error
boundary): the database (password masked), what went wrong and what to do; the traceback
only with `tasrp --debug` (docs/platform.md, "Failure modes").
"""

from __future__ import annotations

import sys
from typing import Annotated, Any

import typer

from tasrp.cli import database, evaluate, results, work
from tasrp.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    database_in_use,
    show_tracebacks,
    stdout_to_stderr,
)


class TasrpApp(typer.Typer):
    """The `tasrp` app with its error boundary: an exception leaving a command becomes one
    line and exit 1 (environment) or 2 (bad input), unless --debug / TASRP_DEBUG is set."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)
        except Exception as err:
            if show_tracebacks:
                raise
            message, code = describe_error(err, database_in_use[-1] if database_in_use else None)
            typer.echo(f"tasrp: {message}", err=True)
            sys.exit(code)


def describe_error(err: BaseException, database: str | None) -> tuple[str, int]:
    """One line (what went wrong, what to do) and the exit code for an exception that left a
    command; `database` is the --db value in use (shown redacted, its password masked)."""
    message, code = _describe(err, database)
    if database is None:
        return message, code
    from tasrp.store.database import redact_text

    return redact_text(message, database), code


def _describe(err: BaseException, database: str | None) -> tuple[str, int]:
    from sqlalchemy.exc import ArgumentError, DBAPIError

    from tasrp.store.database import DatabaseUrlError, database_problem, redact_url

    where = f"database {redact_url(database)}: " if database else ""
    if isinstance(err, DatabaseUrlError):  # it names the URL itself
        return str(err), EXIT_BAD_INPUT
    if isinstance(err, ArgumentError):
        return f"{where}{err}", EXIT_BAD_INPUT
    if isinstance(err, ImportError) and database:
        return f"{where}{err}; install its driver (PostgreSQL: the `postgres` extra)", EXIT_FAILED
    if isinstance(err, DBAPIError):
        return f"{where}{database_problem(err)}", EXIT_FAILED
    if isinstance(err, OSError):
        reason = err.strerror or str(err).splitlines()[0]
        target = f"{err.filename}: " if err.filename else ""
        return f"{where}{target}{reason}; check the path and its permissions", EXIT_FAILED
    first = (str(err).splitlines() or [""])[0][:300]
    return (
        f"{where}unexpected {type(err).__name__}: {first} (run `tasrp --debug ...` for the "
        "traceback)",
        EXIT_FAILED,
    )


app = TasrpApp(
    name="tasrp",
    help="TASRP multi-UAV pursuit experiments: grids, workers, results.\n\n"
    "Example: tasrp run experiments/smoke.yaml && tasrp status",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)
runs_app = typer.Typer(
    help="List and inspect runs.\n\nExample: tasrp runs list --status failed",
    no_args_is_help=True,
)
db_app = typer.Typer(
    help="Database schema.\n\nExample: tasrp db upgrade --db results.db",
    no_args_is_help=True,
)
app.add_typer(runs_app, name="runs")
app.add_typer(db_app, name="db")


@app.callback()
def _options(
    debug: Annotated[
        bool,
        typer.Option(
            "--debug", envvar="TASRP_DEBUG", help="Show the full traceback of an error."
        ),
    ] = False,
) -> None:
    if debug:
        show_tracebacks.append(True)


app.command()(work.run)
app.command()(work.worker)
app.command()(work.status)
runs_app.command("list")(results.runs_list)
runs_app.command("show")(results.runs_show)
app.command()(results.export)
app.command()(evaluate.evaluate)
db_app.command("upgrade")(database.db_upgrade)
db_app.command("current")(database.db_current)
db_app.command("merge")(database.db_merge)


def register_subcommands(main: typer.Typer) -> None:
    """Attach the commands owned by other modules: `env`, `report` and `check`."""
    with stdout_to_stderr():
        from tasrp.cli.env import env_app
    from tasrp.report.cli import check_command, report_command

    main.add_typer(env_app, name="env")
    main.command("report")(report_command)
    main.command("check")(check_command)


register_subcommands(app)
