"""`tasrp run`, `tasrp worker`, `tasrp status`: queue a grid, execute runs, watch them."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from tasrp.cli.common import (
    BATCH_HELP,
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    BatchOption,
    CheckpointsOption,
    DbOption,
    Executor,
    ExperimentOption,
    JsonOption,
    LeaseOption,
    fail,
    open_db,
    parse_batch,
    print_json,
    rich_console,
    stdout_to_stderr,
)

if TYPE_CHECKING:
    from tasrp.platform.grid import Grid
    from tasrp.store.database import Database


def run(
    grids: Annotated[
        list[Path],
        typer.Argument(
            metavar="GRID...",
            help="Grid spec (YAML), e.g. experiments/smoke.yaml. Several are queued in the "
            "order given and their runs trained together, oldest first, a run that two grids "
            "share once; batches then span the grids.",
        ),
    ],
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
    batch: Annotated[
        str,
        typer.Option(
            "--batch",
            metavar="N|auto",
            help=BATCH_HELP + " Local workers only: Ray tasks train one run each.",
        ),
    ] = "1",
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

    Example: tasrp run experiments/paper-ablation.yaml --batch auto

    Example: tasrp run experiments/paper-ablation.yaml experiments/paper-noise.yaml --batch 7
    """
    batch_size = parse_batch(batch)
    with stdout_to_stderr():
        from tasrp.platform.grid import MAX_CELLS, GridSpecError, load_grid
        from tasrp.platform.queue import enqueue_grid, experiment_id, status_counts
    specs = []
    for grid in grids:
        try:
            specs.append(load_grid(grid, max_cells=max_cells or MAX_CELLS))
        except GridSpecError as err:
            fail(str(err), EXIT_BAD_INPUT)
    names = [spec.name for spec in specs]
    twice = next((name for i, name in enumerate(names) if name in names[:i]), None)
    if twice is not None:
        fail(f"two grids named {twice!r}: give each grid once", EXIT_BAD_INPUT)
    if not queue_only and executor is Executor.ray:
        from tasrp.platform.executors import ExecutorUnavailableError, import_ray

        try:
            import_ray()
        except ExecutorUnavailableError as err:
            fail(str(err), EXIT_BAD_INPUT)

    from tasrp.store.database import database_url

    if isinstance(batch_size, int) and not queue_only and executor is Executor.local:
        for spec in specs:
            _check_batch_fits(spec, batch_size)
    database = open_db(db, create=True, upgrade=True)
    reports = [enqueue_grid(database, spec, retry_failed=retry_failed) for spec in specs]
    if not as_json:
        for report in reports:
            typer.echo(
                f"{report.experiment}: {report.cells} cells, {report.added} queued now, "
                f"{report.existing} already in {database.url}"
                + (f", {report.requeued} failed runs queued again" if report.requeued else "")
            )
    if not queue_only:
        if executor is Executor.ray:
            for name in names:
                _run_ray(database, database_url(db), name, checkpoints, lease_seconds)
        else:
            _run_local(
                database, database_url(db), names, workers, checkpoints,
                lease_seconds, log_dir, show_live=not as_json, batch=batch_size,
            )
    counts = status_counts(database, tuple(experiment_id(database, name) for name in names))
    database.close()
    summary: dict[str, Any] = {"database": database.url}
    if len(reports) == 1:
        summary.update(vars(reports[0]))
    else:
        summary["experiments"] = [vars(report) for report in reports]
    summary["counts"] = counts
    if as_json:
        print_json(summary)
    elif not queue_only:
        typer.echo(" ".join(f"{k}={v}" for k, v in counts.items()))
    if not queue_only and (counts["failed"] or counts["queued"] or counts["running"]):
        raise typer.Exit(EXIT_FAILED)


def _check_batch_fits(grid: Grid, batch: int) -> None:
    """On a machine without GPUs, refuse (exit 2, nothing queued) a `--batch` that one of
    the grid's batch programs would not fit in the host's available memory; with GPUs each
    worker checks its card before it claims (`tasrp.platform.worker.run_worker`)."""
    from tasrp.platform.executors import visible_gpus

    if batch <= 1 or visible_gpus():
        return
    with stdout_to_stderr():
        from tasrp.config import batch_config
        from tasrp.platform.batch_size import BatchTooLargeError, check_batch_fits
    programs = {batch_config(cell.config): cell.config for cell in grid.cells}
    try:
        for config in programs.values():
            check_batch_fits(config, batch)
    except BatchTooLargeError as err:
        fail(str(err), EXIT_BAD_INPUT)


def _run_local(
    database: Database,
    url: str,
    experiments: list[str],
    workers: int | None,
    checkpoints: Path,
    lease_seconds: float,
    log_dir: Path,
    show_live: bool,
    batch: int | str = 1,
) -> None:
    import signal

    from tasrp.platform.executors import default_worker_count, start_local_workers, visible_gpus

    gpus = visible_gpus()
    count = workers or default_worker_count(gpus)
    started = start_local_workers(
        url, count, experiments=experiments, checkpoints=checkpoints,
        lease_seconds=lease_seconds, log_dir=log_dir, gpus=gpus, batch=batch,
    )
    if show_live:
        typer.echo(f"{count} worker(s), logs in {log_dir}/", err=True)
    try:
        watched = experiments[0] if len(experiments) == 1 else None
        _watch(database, watched, lambda: all(w.finished() for w in started), show_live)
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
    from tasrp.store.export_queries import run_rows

    def queued() -> list[int]:
        rows = run_rows(database, experiment, filters={"status": "queued"})
        return [row["id"] for row in rows]

    with stdout_to_stderr():
        run_with_ray(
            url, queued(), checkpoints=checkpoints.resolve(), lease_seconds=lease_seconds,
            pending=queued,
        )


def _watch(database: Database, experiment: str | None, finished: Any, show_live: bool) -> None:
    """Poll the database once a second until `finished()`: live bars on a terminal, else
    plain progress lines on stderr (per run and for the grid, every 30 s or 10 % of a
    budget, and at each change of phase; tasrp.platform.progress.ProgressLines)."""
    from tasrp.platform.progress import LiveProgress, ProgressLines, read_status

    console = rich_console()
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


def worker(
    db: DbOption = "tasrp.db",
    worker_id: Annotated[
        str | None, typer.Option(help="Name stored with the runs [default: <host>-<pid>].")
    ] = None,
    experiment: Annotated[
        list[str] | None,
        typer.Option(
            "--experiment", "-e",
            help="Only runs of this experiment (grid name); repeat for several [default: all].",
        ),
    ] = None,
    max_runs: Annotated[int | None, typer.Option(min=1, help="Leave after this many runs.")] = None,
    wait: Annotated[
        bool, typer.Option("--wait", help="Keep polling for new work when the queue is empty.")
    ] = False,
    poll_seconds: Annotated[float, typer.Option(min=0.1, help="Polling interval.")] = 5.0,
    checkpoints: CheckpointsOption = Path("checkpoints"),
    lease_seconds: LeaseOption = 60.0,
    batch: BatchOption = "1",
    device_group: Annotated[
        str | None,
        typer.Option(
            help="Name of the device this worker shares with other workers (its GPU, or the "
            "CPU): give theirs the same name. An attempt's device time is its wall time "
            "shared among the attempts of its group open at each instant (Table 8). "
            "`tasrp run` names one per GPU for the workers it starts [default: none, the "
            "device is this worker's alone].",
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Claim and execute queued runs until none is left (join from any shell or host).

    SIGTERM or Ctrl-C: the current batch checkpoints and goes back to the queue.

    Example: tasrp worker --db postgresql+psycopg://tasrp@db-host/tasrp --experiment paper-main

    Example: tasrp worker --experiment paper-main --batch auto
    """
    batch_size = parse_batch(batch)
    import logging
    import threading

    with stdout_to_stderr():
        from tasrp.platform.worker import (
            WorkerOptions,
            check_device_group,
            default_worker_id,
            install_stop_signals,
            run_worker,
        )
    try:
        check_device_group(device_group)
    except ValueError as err:
        fail(f"--device-group: {err}", EXIT_BAD_INPUT)

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)  # its per-open INFO lines are noise
    open_db(db, upgrade=True).close()  # bad input (a missing file) exits here with its code
    options = WorkerOptions(
        db=db,
        worker_id=worker_id or default_worker_id(),
        checkpoints=checkpoints,
        lease_seconds=lease_seconds,
        experiments=tuple(experiment or ()),
        max_runs=max_runs,
        wait=wait,
        poll_seconds=poll_seconds,
        batch=batch_size,
        device_group=device_group,
    )
    stop = threading.Event()
    install_stop_signals(stop)
    from tasrp.platform.batch_size import BatchTooLargeError

    try:
        summary = run_worker(options, stop_requested=stop)
    except KeyError as err:
        fail(f"no experiment named {err.args[0]!r}", EXIT_BAD_INPUT)
    except BatchTooLargeError as err:
        fail(str(err), EXIT_BAD_INPUT)
    outcome = vars(summary)
    if as_json:
        print_json({"worker_id": options.worker_id, **outcome})
    else:
        typer.echo(" ".join(f"{k}={len(v)}" for k, v in outcome.items()))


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

    database = open_db(db)
    try:
        snapshot = read_status(database, experiment)
    except KeyError:
        fail(f"no experiment named {experiment!r}", EXIT_BAD_INPUT)
    if watch:
        def finished() -> bool:
            counts = read_status(database, experiment).counts()
            return counts["queued"] + counts["running"] == 0

        _watch(database, experiment, finished, show_live=True)
        snapshot = read_status(database, experiment)
    database.close()
    if as_json:
        print_json(snapshot.as_dict())
        return
    console = rich_console()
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
