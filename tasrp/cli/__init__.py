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

import contextlib
import json
import sys
import time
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
_database_in_use: list[str] = []
_show_tracebacks: list[bool] = []  # set by --debug / TASRP_DEBUG


class TasrpApp(typer.Typer):
    """The `tasrp` app with its error boundary: an exception leaving a command becomes one
    line and exit 1 (environment) or 2 (bad input), unless --debug / TASRP_DEBUG is set."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)
        except Exception as err:
            if _show_tracebacks:
                raise
            message, code = describe_error(err, _database_in_use[-1] if _database_in_use else None)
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
        _show_tracebacks.append(True)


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
SEED_GROUP_HELP = (
    "Train up to N queued runs that differ only in seed as one vmapped program (a seed "
    "group; each run keeps its own checkpoint, results and outcome). Helps small env counts "
    "on a big GPU, e.g. --seed-group 3 for the paper's 3 seeds at 1,024 envs."
)


def _fail(message: str, code: int = EXIT_FAILED) -> NoReturn:
    typer.echo(f"tasrp: {message}", err=True)
    raise typer.Exit(code)


def _print_json(value: Any) -> None:
    typer.echo(json.dumps(value, indent=2, default=str))


def _open(target: str, *, create: bool = False, upgrade: bool = False) -> Database:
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

    _database_in_use.append(target)
    try:
        return open_database(target, must_exist=not create, upgrade=upgrade)
    except DatabaseMissingError as err:
        _fail(f"{err} (create one with `tasrp run GRID --db {target}`)", EXIT_BAD_INPUT)
    except SchemaError as err:
        _fail(f"database {redact_url(database_url(target))}: {err}")


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Route prints to stderr while importing the training stack or running Ray tasks.

    mujoco.mjx prints 'Failed to import warp' to stdout when imported, in this process or
    in a Ray task, whose output Ray forwards here; stdout must carry nothing but a
    command's own output (--json, CSV).
    """
    with contextlib.redirect_stdout(sys.stderr):
        yield


def _console() -> Any:
    """A rich console; 160 columns wide when writing to a file or pipe (tables stay whole)."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=160)


@app.command()
def run(
    grid: Annotated[Path, typer.Argument(help="Grid spec (YAML), e.g. experiments/smoke.yaml.")],
    db: DbOption = "tasrp.db",
    workers: Annotated[
        int | None,
        typer.Option(min=1, help="Local workers [default: one per GPU, or 1 without GPUs]."),
    ] = None,
    queue_only: Annotated[
        bool, typer.Option("--queue-only", help="Queue the runs and exit; workers join later.")
    ] = False,
    executor: Annotated[
        Executor, typer.Option(help="local: worker subprocesses; ray: one Ray task per run.")
    ] = Executor.local,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Queue failed runs again, fresh attempts.")
    ] = False,
    checkpoints: CheckpointsOption = Path("checkpoints"),
    lease_seconds: LeaseOption = 60.0,
    log_dir: Annotated[Path, typer.Option(help="Where local workers write their logs.")] = Path(
        "runs/logs"
    ),
    seed_group: Annotated[
        int,
        typer.Option(
            min=1,
            help=SEED_GROUP_HELP + " Local workers only: Ray tasks train one run each.",
        ),
    ] = 1,
    max_cells: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Refuse a grid of more cells than this (a typo's guard) [default: 100,000, "
            "tasrp.platform.grid.MAX_CELLS].",
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Queue every cell of GRID not yet in the database, then run workers until it is finished.

    Re-running the same grid queues nothing new and resumes what is unfinished; finished
    runs are never redone.

    Example: tasrp run experiments/smoke.yaml --workers 2

    Example: tasrp run experiments/paper-main.yaml --seed-group 3
    """
    with _stdout_to_stderr():
        from tasrp.platform.grid import MAX_CELLS, GridSpecError, load_grid
        from tasrp.platform.queue import enqueue_grid, experiment_id, status_counts
    try:
        spec = load_grid(grid, max_cells=max_cells or MAX_CELLS)
    except GridSpecError as err:
        _fail(str(err), EXIT_BAD_INPUT)
    if not queue_only and executor is Executor.ray:
        from tasrp.platform.executors import ExecutorUnavailableError, import_ray

        try:
            import_ray()
        except ExecutorUnavailableError as err:
            _fail(str(err), EXIT_BAD_INPUT)

    from tasrp.store.database import database_url

    database = _open(db, create=True, upgrade=True)
    report = enqueue_grid(database, spec, retry_failed=retry_failed)
    summary: dict[str, Any] = {"database": database.url, **vars(report)}
    if not as_json:
        typer.echo(
            f"{report.experiment}: {report.cells} cells, {report.added} queued now, "
            f"{report.existing} already in {database.url}"
            + (f", {report.requeued} failed runs queued again" if report.requeued else "")
        )
    if not queue_only:
        if executor is Executor.ray:
            _run_ray(database, database_url(db), report.experiment, checkpoints, lease_seconds)
        else:
            _run_local(
                database, database_url(db), report.experiment, workers, checkpoints,
                lease_seconds, log_dir, show_live=not as_json, seed_group=seed_group,
            )
    counts = status_counts(database, experiment_id(database, report.experiment))
    database.close()
    summary["counts"] = counts
    if as_json:
        _print_json(summary)
    elif not queue_only:
        typer.echo(" ".join(f"{k}={v}" for k, v in counts.items()))
    if not queue_only and (counts["failed"] or counts["queued"] or counts["running"]):
        raise typer.Exit(EXIT_FAILED)


def _run_local(
    database: Database,
    url: str,
    experiment: str,
    workers: int | None,
    checkpoints: Path,
    lease_seconds: float,
    log_dir: Path,
    show_live: bool,
    seed_group: int = 1,
) -> None:
    import signal

    from tasrp.platform.executors import default_worker_count, start_local_workers, visible_gpus

    gpus = visible_gpus()
    count = workers or default_worker_count(gpus)
    started = start_local_workers(
        url, count, experiment=experiment, checkpoints=checkpoints,
        lease_seconds=lease_seconds, log_dir=log_dir, gpus=gpus, seed_group=seed_group,
    )
    if show_live:
        typer.echo(f"{count} worker(s), logs in {log_dir}/", err=True)
    try:
        _watch(database, experiment, lambda: all(w.finished() for w in started), show_live)
    except KeyboardInterrupt:
        typer.echo("stopping workers (they checkpoint first) ...", err=True)
        for worker in started:
            if not worker.finished():
                worker.process.send_signal(signal.SIGTERM)
        for worker in started:
            worker.process.wait()
    finally:
        for worker in started:
            worker.close()
    broken = [w for w in started if w.process.returncode not in (0, None)]
    for worker in broken:
        tail = worker.log_path.read_text(errors="replace").splitlines()[-5:]
        typer.echo(f"worker exited with {worker.process.returncode}; {worker.log_path}:", err=True)
        for line in tail:
            typer.echo(f"  {line}", err=True)


def _run_ray(
    database: Database, url: str, experiment: str, checkpoints: Path, lease_seconds: float
) -> None:
    from tasrp.platform.executors import run_with_ray
    from tasrp.platform.export import run_rows

    def queued() -> list[int]:
        rows = run_rows(database, experiment, filters={"status": "queued"})
        return [row["id"] for row in rows]

    with _stdout_to_stderr():
        run_with_ray(
            url, queued(), checkpoints=checkpoints.resolve(), lease_seconds=lease_seconds,
            pending=queued,
        )


def _watch(database: Database, experiment: str | None, finished: Any, show_live: bool) -> None:
    """Poll the database once a second until `finished()`: live bars on a terminal, else
    plain progress lines on stderr (per run and for the grid, every 30 s or 10 % of a
    budget, and at each change of phase; tasrp.platform.progress.ProgressLines)."""
    from tasrp.platform.progress import LiveProgress, ProgressLines, read_status

    console = _console()
    if not show_live:
        while not finished():
            time.sleep(1.0)
        return
    if not console.is_terminal:
        lines = ProgressLines(experiment or "all runs", lambda line: typer.echo(line, err=True))
        while True:
            lines.update(read_status(database, experiment))
            if finished():
                break
            time.sleep(1.0)
        lines.update(read_status(database, experiment))
        return
    with LiveProgress(console) as live:
        while True:
            live.update(read_status(database, experiment))
            if finished():
                break
            time.sleep(1.0)


@app.command()
def worker(
    db: DbOption = "tasrp.db",
    worker_id: Annotated[
        str | None, typer.Option(help="Name stored with the runs [default: <host>-<pid>].")
    ] = None,
    experiment: ExperimentOption = None,
    max_runs: Annotated[int | None, typer.Option(min=1, help="Leave after this many runs.")] = None,
    wait: Annotated[
        bool, typer.Option("--wait", help="Keep polling for new work when the queue is empty.")
    ] = False,
    poll_seconds: Annotated[float, typer.Option(min=0.1, help="Polling interval.")] = 5.0,
    checkpoints: CheckpointsOption = Path("checkpoints"),
    lease_seconds: LeaseOption = 60.0,
    seed_group: Annotated[int, typer.Option(min=1, help=SEED_GROUP_HELP)] = 1,
    device_workers: Annotated[
        int,
        typer.Option(
            min=1,
            help="Workers sharing this one's device (its GPU, or the CPU without one): a run's "
            "device time is its wall time over this times its seed group's size (Table 8). "
            "`tasrp run` sets it for the workers it starts.",
        ),
    ] = 1,
    as_json: JsonOption = False,
) -> None:
    """Claim and execute queued runs until none is left (join from any shell or host).

    SIGTERM or Ctrl-C: the current run (or seed group) checkpoints and goes back to the queue.

    Example: tasrp worker --db postgresql+psycopg://tasrp@db-host/tasrp --experiment paper-main

    Example: tasrp worker --experiment paper-main --seed-group 3
    """
    import logging
    import threading

    with _stdout_to_stderr():
        from tasrp.platform.worker import (
            WorkerOptions,
            default_worker_id,
            install_stop_signals,
            run_worker,
        )

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)  # its per-open INFO lines are noise
    _open(db, upgrade=True).close()  # bad input (a missing file) exits here with its code
    options = WorkerOptions(
        db=db,
        worker_id=worker_id or default_worker_id(),
        checkpoints=checkpoints,
        lease_seconds=lease_seconds,
        experiment=experiment,
        max_runs=max_runs,
        wait=wait,
        poll_seconds=poll_seconds,
        seed_group=seed_group,
        device_workers=device_workers,
    )
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        summary = run_worker(options, stop_requested=stop)
    except KeyError:
        _fail(f"no experiment named {experiment!r}", EXIT_BAD_INPUT)
    outcome = vars(summary)
    if as_json:
        _print_json({"worker_id": options.worker_id, **outcome})
    else:
        typer.echo(" ".join(f"{k}={len(v)}" for k, v in outcome.items()))


@app.command()
def status(
    db: DbOption = "tasrp.db",
    experiment: ExperimentOption = None,
    watch: Annotated[
        bool, typer.Option("--watch", help="Live progress bars until nothing is left to run.")
    ] = False,
    as_json: JsonOption = False,
) -> None:
    """Runs per experiment (queued / running / done / failed), progress, throughput, ETA.

    Example: tasrp status --experiment paper-main
    """
    from tasrp.platform.progress import experiments_table, read_status, runs_table

    database = _open(db)
    try:
        snapshot = read_status(database, experiment)
    except KeyError:
        _fail(f"no experiment named {experiment!r}", EXIT_BAD_INPUT)
    if watch:
        def finished() -> bool:
            counts = read_status(database, experiment).counts()
            return counts["queued"] + counts["running"] == 0

        _watch(database, experiment, finished, show_live=True)
        snapshot = read_status(database, experiment)
    database.close()
    if as_json:
        _print_json(snapshot.as_dict())
        return
    console = _console()
    console.print(experiments_table(snapshot))
    shown = [r for r in snapshot.runs if experiment is not None or r.status == "running"]
    if shown:
        console.print(runs_table(shown, title=experiment or "running"))
    from tasrp.store.database import redact_text

    for line in status_lines(snapshot, redact_text(db, db)):
        console.print(line, highlight=False)


def status_lines(snapshot: Any, db: str) -> list[str]:
    """The lines under `tasrp status`'s tables: stale leases, then throughput and ETA of
    the live runs, or that nothing runs (and how to start what is queued on `db`, a
    password-free spelling of the database)."""
    from tasrp.platform.progress import format_duration, format_steps

    lines = []
    if snapshot.stale_runs:
        ids = ", ".join(str(r.id) for r in snapshot.stale_runs)
        lines.append(
            f"stale: run(s) {ids} (lease expired, worker gone; the next worker's claim "
            "reclaims them)"
        )
    queued = snapshot.counts()["queued"] + len(snapshot.stale_runs)
    if snapshot.live_runs:
        lines.append(
            f"throughput {format_steps(snapshot.throughput)} env steps/s, "
            f"ETA {format_duration(snapshot.eta_s)}"
        )
    elif queued:
        lines.append(
            f"nothing running; {queued} run(s) waiting: start a worker with "
            f"`tasrp worker --db {db}`"
        )
    else:
        lines.append("nothing running and nothing queued")
    return lines


@runs_app.command("list")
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
    from tasrp.platform.export import run_rows
    from tasrp.store.schema import RUN_STATUSES

    if run_status is not None and run_status not in RUN_STATUSES:
        _fail(f"--status {run_status!r}: allowed: one of {list(RUN_STATUSES)}", EXIT_BAD_INPUT)
    database = _open(db)
    filters = {"status": run_status, "algorithm": algorithm, "scenario": scenario,
               "noise": noise, "seed": seed}
    try:
        _experiment_must_exist(database, experiment)
        rows = run_rows(database, experiment, filters=filters)
    finally:
        database.close()
    if as_json:
        _print_json(rows)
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
    _console().print(table)


def _experiment_must_exist(database: Database, experiment: str | None) -> None:
    if experiment is None:
        return
    with _stdout_to_stderr():
        from tasrp.platform.queue import experiment_id
    try:
        experiment_id(database, experiment)
    except KeyError:
        _fail(f"no experiment named {experiment!r}", EXIT_BAD_INPUT)


@runs_app.command("show")
def runs_show(
    run_ref: Annotated[str, typer.Argument(metavar="RUN", help="Run id or config-hash prefix.")],
    db: DbOption = "tasrp.db",
    as_json: JsonOption = False,
) -> None:
    """One run: status, error, provenance, evaluation means, curves, artifacts, attempts,
    config.

    Example: tasrp runs show 3
    """
    from tasrp.platform.export import find_run, run_details

    database = _open(db)
    try:
        run_id = find_run(database, run_ref)
        if run_id is None:
            _fail(f"no run {run_ref!r} (give an id or a unique config-hash prefix)",
                  EXIT_BAD_INPUT)
        details = run_details(database, run_id)
    finally:
        database.close()
    if as_json:
        _print_json(details)
        return
    console = _console()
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


@app.command()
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
    from tasrp.platform.export import EXPORT_COLUMNS, table_rows, write_csv, write_json

    database = _open(db)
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


@db_app.command("upgrade")
def db_upgrade(db: DbOption = "tasrp.db", as_json: JsonOption = False) -> None:
    """Create the database or migrate its schema to the newest revision.

    Example: tasrp db upgrade --db postgresql+psycopg://tasrp@db-host/tasrp
    """
    from tasrp.store.database import head_revision, schema_revision

    database = _open(db, create=True, upgrade=True)
    revision = schema_revision(database.engine)
    result = {"database": database.url, "revision": revision, "head": head_revision()}
    database.close()
    if as_json:
        _print_json(result)
    else:
        typer.echo(f"{result['database']}: schema at revision {revision} (head)")


@db_app.command("current")
def db_current(db: DbOption = "tasrp.db", as_json: JsonOption = False) -> None:
    """The schema revision of the database and of this tasrp (changes nothing).

    Example: tasrp db current --json
    """
    from tasrp.store.database import (
        create_database_engine,
        database_url,
        head_revision,
        redact_url,
        sqlite_path,
    )

    url = database_url(db)
    _database_in_use.append(db)
    path = sqlite_path(url)
    if path is not None and not path.exists():
        _fail(f"no database at {path}", EXIT_BAD_INPUT)
    engine = create_database_engine(url)
    try:
        from tasrp.store.database import schema_revision

        revision = schema_revision(engine)
    finally:
        engine.dispose()
    result = {"database": redact_url(url), "revision": revision, "head": head_revision()}
    if as_json:
        _print_json(result)
    else:
        typer.echo(f"{result['database']}: revision {revision}, this tasrp's head {result['head']}")


@db_app.command("merge")
def db_merge(
    source: Annotated[str, typer.Argument(help="Database to read (a device session's).")],
    into: Annotated[str, typer.Option(help="Database to write.")] = "registry/results.db",
    source_checkpoints: Annotated[
        Path, typer.Option(help="The source's checkpoint folder (<config_hash>/ per run).")
    ] = Path("checkpoints"),
    artifacts: Annotated[
        Path, typer.Option(help="Where the merged runs' trajectory files are copied.")
    ] = Path("registry/artifacts"),
    prefer: Annotated[
        MergePrefer | None,
        typer.Option(
            help="A run done in both with different results: keep this side's [default: "
            "refuse]."
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Copy the finished runs of SOURCE, with their curves, evaluations and trajectories,
    into --into (created if missing). Runs already done there are left alone, so merging
    twice changes nothing. Trajectory paths are stored relative to the current folder.
    The whole source is checked first: on any problem nothing is written (exit 2 for a
    bad source or a conflict, 1 for an unreadable one).

    Example: tasrp db merge /tmp/session/tasrp.db --source-checkpoints /tmp/session/checkpoints
    """
    from tasrp.platform.merge import MergeError, MergeRefusedError, merge_into, read_source

    def refuse(err: MergeError) -> NoReturn:
        _fail(str(err), EXIT_BAD_INPUT if isinstance(err, MergeRefusedError) else EXIT_FAILED)

    source_db = _open(source)
    try:
        plan = read_source(source_db, source_checkpoints, artifacts, Path.cwd())
    except MergeError as err:
        refuse(err)
    finally:
        source_db.close()
    target_db = _open(into, create=True, upgrade=True)  # created only once the source passed
    try:
        report = merge_into(plan, target_db, None if prefer is None else prefer.value)
    except MergeError as err:
        refuse(err)
    finally:
        target_db.close()
    result = {
        "source": source_db.url,
        "target": target_db.url,
        "merged": len(report.merged),
        "already_there": len(report.already_there),
        "not_done": report.not_done,
        "kept_target": len(report.kept_target),
        "experiments": report.experiments,
    }
    if as_json:
        _print_json(result)
    else:
        typer.echo(
            f"{result['merged']} run(s) merged into {result['target']}, "
            f"{result['already_there']} already there, {result['not_done']} not done left behind"
            + (f", {result['kept_target']} kept the target's results" if report.kept_target else "")
        )


def register_subcommands(main: typer.Typer) -> None:
    """Attach the commands owned by other modules: `env`, `report` and `check`."""
    with _stdout_to_stderr():
        from tasrp.cli.env import env_app
    from tasrp.report.cli import check_command, report_command

    main.add_typer(env_app, name="env")
    main.command("report")(report_command)
    main.command("check")(check_command)


register_subcommands(app)
