"""`tasrp runs list`, `tasrp runs show`, `tasrp export`: read the results."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from tasrp.cli.common import (
    EXIT_BAD_INPUT,
    DbOption,
    ExperimentOption,
    ExportFormat,
    ExportTable,
    JsonOption,
    fail,
    open_db,
    print_json,
    rich_console,
    stdout_to_stderr,
)

if TYPE_CHECKING:
    from tasrp.store.database import Database


def runs_list(
    db: DbOption = "tasrp.db",
    experiment: ExperimentOption = None,
    run_status: Annotated[
        str | None, typer.Option("--status", help="queued, running, done or failed.")
    ] = None,
    algorithm: Annotated[str | None, typer.Option(help="e.g. tasrp, mappo.")] = None,
    scenario: Annotated[str | None, typer.Option(help="Training layouts, e.g. mixed.")] = None,
    noise: Annotated[str | None, typer.Option(help="clean or noisy.")] = None,
    seed: Annotated[int | None, typer.Option(help="Training seed.")] = None,
    as_json: JsonOption = False,
) -> None:
    """Runs matching every filter given.

    Example: tasrp runs list --experiment paper-main --algorithm tasrp --status done
    """
    from tasrp.store.export_queries import run_rows
    from tasrp.store.schema import RUN_STATUSES

    if run_status is not None and run_status not in RUN_STATUSES:
        fail(f"--status {run_status!r}: allowed: one of {list(RUN_STATUSES)}", EXIT_BAD_INPUT)
    database = open_db(db)
    filters = {"status": run_status, "algorithm": algorithm, "scenario": scenario,
               "noise": noise, "seed": seed}
    try:
        _experiment_must_exist(database, experiment)
        rows = run_rows(database, experiment, filters=filters)
    finally:
        database.close()
    if as_json:
        print_json(rows)
        return
    from rich.table import Table

    table = Table(title=f"{len(rows)} run(s)")
    headers = {"id": "id", "algorithm": "algorithm", "scenario": "layouts", "noise": "noise",
               "seed": "seed", "status": "status", "attempts": "tries", "wall_time_s": "wall s",
               "config_hash": "hash"}
    for header in headers.values():
        table.add_column(header, no_wrap=True)
    for row in rows:
        cells = {**row, "config_hash": row["config_hash"][:8],
                 "attempts": f"{row['attempts']}/{row['max_attempts']}",
                 "wall_time_s": f"{row['wall_time_s']:.0f}"}
        table.add_row(*(str(cells[c]) for c in headers))
    rich_console().print(table)


def _experiment_must_exist(database: Database, experiment: str | None) -> None:
    if experiment is None:
        return
    with stdout_to_stderr():
        from tasrp.platform.queue import experiment_id
    try:
        experiment_id(database, experiment)
    except KeyError:
        fail(f"no experiment named {experiment!r}", EXIT_BAD_INPUT)


def runs_show(
    run_ref: Annotated[str, typer.Argument(metavar="RUN", help="Run id or config-hash prefix.")],
    db: DbOption = "tasrp.db",
    as_json: JsonOption = False,
) -> None:
    """One run: status, error, provenance, evaluation means, curves, artifacts, attempts,
    config.

    Example: tasrp runs show 3
    """
    from tasrp.platform.export import run_details
    from tasrp.store.export_queries import find_run

    database = open_db(db)
    try:
        run_id = find_run(database, run_ref)
        if run_id is None:
            fail(f"no run {run_ref!r} (give an id or a unique config-hash prefix)",
                  EXIT_BAD_INPUT)
        details = run_details(database, run_id)
    finally:
        database.close()
    if as_json:
        print_json(details)
        return
    console = rich_console()
    skip = {
        "config", "evaluation_means", "curve_points", "artifacts", "package_versions", "attempts",
    }
    for key, value in _iso_times(details).items():
        if key not in skip:
            console.print(f"[bold]{key}[/bold]: {value}", highlight=False)
    console.print(f"[bold]package_versions[/bold]: {details['package_versions']}")
    for scenario, means in details["evaluation_means"].items():
        console.print(f"[bold]eval {scenario}[/bold]: {means}")
    console.print(f"[bold]curve points[/bold]: {details['curve_points']}")
    for artifact in details["artifacts"]:
        console.print(f"[bold]artifact[/bold]: {artifact}")
    for attempt in details["attempts"]:
        console.print(
            f"[bold]attempt {attempt['number']}[/bold]: {_iso_times(attempt)}", highlight=False
        )
    console.print_json(json.dumps(details["config"]))


def _iso_times(row: dict[str, Any]) -> dict[str, Any]:
    """`row` with its `*_at` epoch seconds (the store's clock) as ISO 8601 UTC dates."""
    from datetime import UTC, datetime

    return {
        key: datetime.fromtimestamp(value, UTC).isoformat(timespec="seconds")
        if key.endswith("_at") and isinstance(value, int | float) else value
        for key, value in row.items()
    }


def export(
    table: Annotated[ExportTable, typer.Argument(help="What to export.")] = ExportTable.evaluations,
    db: DbOption = "tasrp.db",
    experiment: ExperimentOption = None,
    output_format: Annotated[ExportFormat, typer.Option("--format", help="csv or json.")] = (
        ExportFormat.csv
    ),
    out: Annotated[Path | None, typer.Option(help="Output file [default: stdout].")] = None,
    include_unfinished: Annotated[
        bool,
        typer.Option("--include-unfinished", help="Also rows of runs not done (may be partial)."),
    ] = False,
) -> None:
    """Results as CSV or JSON: evaluation rounds, runs, training curves, or attempts (each
    claim of a run: worker, commit, device, time, env steps).

    Only finished runs unless --include-unfinished.

    Example: tasrp export evaluations --experiment paper-main --out paper-main.csv

    Example: tasrp export attempts --db registry/results.db --format json
    """
    from tasrp.platform.export import write_csv, write_json
    from tasrp.store.export_queries import EXPORT_COLUMNS, table_rows

    database = open_db(db)
    try:
        _experiment_must_exist(database, experiment)
        rows = table_rows(database, table.value, experiment, include_unfinished=include_unfinished)
    finally:
        database.close()
    handle = sys.stdout if out is None else out.open("w", newline="")
    try:
        if output_format is ExportFormat.csv:
            count = write_csv(rows, handle, EXPORT_COLUMNS[table.value])
        else:
            count = write_json(rows, handle)
    finally:
        if out is not None:
            handle.close()
    if out is not None:
        typer.echo(f"{count} {table.value} rows -> {out}", err=True)
