"""Typer commands `report_command` (`tasrp report`) and `check_command` (`tasrp check`).

They are plain functions; `tasrp.cli` registers them on the main app. Exit codes follow
`tasrp.cli`: 0 success; 1 the work failed (a metric regressed, the smoke grid did not
finish, a database error); 2 bad input (unknown names, a malformed or absent baseline, a
baseline key missing from the database, a missing database file).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

if TYPE_CHECKING:
    from tasrp.report.gate import Baseline, Comparison

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
SMOKE_GRID = Path("experiments/smoke.yaml")
_SMOKE_TAIL_LINES = 20
HTML_FILE = "index.html"


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Route prints to stderr while importing the package's modules: importing the
    environment (via tasrp.config) makes mujoco.mjx print to stdout, which must carry only
    this command's own output."""
    with contextlib.redirect_stdout(sys.stderr):
        yield


def _fail(message: str, code: int = EXIT_FAILED) -> NoReturn:
    typer.echo(f"tasrp: {message}", err=True)
    raise typer.Exit(code)


def _console() -> Any:
    """A rich console; 160 columns wide when writing to a file or pipe (tables stay whole)."""
    from rich.console import Console

    console = Console()
    return console if console.is_terminal else Console(width=160)


@contextlib.contextmanager
def _database_errors(db: str) -> Iterator[None]:
    """Exit 2 for a missing database file, 1 for an unreadable schema or database."""
    from sqlalchemy.exc import SQLAlchemyError

    from tasrp.store.database import DatabaseMissingError, SchemaError, redact_text

    try:
        yield
    except DatabaseMissingError as err:
        _fail(f"{err} (create one with `tasrp run GRID --db {db}`)", EXIT_BAD_INPUT)
    except SchemaError as err:
        _fail(str(err))
    except SQLAlchemyError as err:
        _fail(f"cannot read the database: {redact_text(str(err), db)}")


def _read_data(db: str) -> Any:
    """The report data of `db` (tasrp.report.data.ReportData)."""
    with _stdout_to_stderr():
        from tasrp.report.data import load_report_data
    with _database_errors(db):
        return load_report_data(db)


# --------------------------------------------------------------------------- report

_TABLE_HELP = (
    "summary (Table 2), main (6), ci (7), time (8), noise (9), ablation (10), "
    "claims (the paper's claims against tables 6, 8, 9, 10: holds / does not hold), "
    "calibration (validation-protocol runs against issue 30's targets)"
)
_FIGURE_HELP = (
    "success (Figure 3), crash (4), collisions (5), tradeoff (6), layouts (7), "
    "trajectories (8), ablation-curves (9), ablation-tradeoff (10), diagnostics (entropy, "
    "policy std, lambda_c, episode cost of the calibration runs)"
)


class TableFormat(StrEnum):
    md = "md"
    csv = "csv"
    json = "json"
    tex = "tex"


def default_out_dir(db: str) -> Path:
    """`reports/<database name>/`: a build from `tasrp.db` goes to `reports/tasrp/`, never
    over the committed `reports/` (built from registry/results.db with `--out reports`)."""
    from sqlalchemy.engine import make_url

    from tasrp.store.database import database_url, sqlite_path

    url = database_url(db)
    path = sqlite_path(url)
    name = path.stem if path is not None else Path(make_url(url).database or "").stem
    return Path("reports") / (name or "database")


def report_command(
    table: Annotated[
        list[str] | None,
        typer.Option("--table", "-t", help=f"A table to build (repeatable): {_TABLE_HELP}."),
    ] = None,
    figure: Annotated[
        list[str] | None,
        typer.Option("--figure", "-f", help=f"A figure to build (repeatable): {_FIGURE_HELP}."),
    ] = None,
    all: Annotated[
        bool, typer.Option("--all", help="Every table and figure, and index.html, into files.")
    ] = False,
    db: Annotated[
        str,
        typer.Option(
            "--db",
            envvar="TASRP_DB",
            help="Database: a SQLAlchemy URL (postgresql+psycopg://...) or a SQLite file path.",
        ),
    ] = "tasrp.db",
    out: Annotated[
        Path | None,
        typer.Option(
            help="Write files into this folder (README.md names every file) [default: tables "
            "print in the terminal and nothing is written; --all and figures go to "
            "reports/<database name>/]. The committed reports/ are rebuilt with --out reports."
        ),
    ] = None,
    output_format: Annotated[
        TableFormat | None,
        typer.Option(
            "--format",
            help="Print the tables to stdout as md, csv, json or tex (for piping) instead of "
            "a terminal table; writes nothing.",
        ),
    ] = None,
    training_scenario: Annotated[
        str | None,
        typer.Option(
            help="Training layout distribution to report (mixed, random, blocking, gate) "
            "[default: the only one the done runs use]."
        ),
    ] = None,
    experiment: Annotated[
        list[str] | None,
        typer.Option(
            "--experiment",
            "-e",
            help="Report only the runs of this grid (repeatable) [default: every run].",
        ),
    ] = None,
) -> None:
    """Show tables from the database in the terminal, or rebuild tables (Markdown, LaTeX,
    CSV), figures (PNG, PDF) and index.html into a folder.

    Only finished runs count; absent cells show MISSING with the grid that fills them.
    Runs that one cell would pool as its seeds must share their config beyond the seed;
    where they do not, choose the grids with --experiment.

    Example: tasrp report --table ablation --db registry/results.db

    Example: tasrp report --table main --format csv > table6.csv

    Example: tasrp report --all --db registry/results.db -e paper-main -e paper-ablation
    """
    from tasrp.env.params import SCENARIOS
    from tasrp.report.names import ReportRequestError, resolve_request

    try:
        tables, figures = resolve_request(table or [], figure or [], all)
    except ReportRequestError as err:
        _fail(str(err), EXIT_BAD_INPUT)
    if training_scenario is not None and training_scenario not in SCENARIOS:
        _fail(f"training scenario {training_scenario!r}; allowed: {', '.join(SCENARIOS)}",
              EXIT_BAD_INPUT)
    if output_format is not None and (figures or out is not None):
        _fail("--format prints tables to stdout; leave out --all, --figure and --out",
              EXIT_BAD_INPUT)
    if out is None and not figures:
        _show_tables(db, tables, output_format, training_scenario, experiment or [])
        return
    _write_report(db, out or default_out_dir(db), tables, figures, all, training_scenario,
                  experiment or [])


def _show_tables(
    db: str, tables: list[str], output_format: TableFormat | None,
    training_scenario: str | None, experiments: list[str],
) -> None:
    """Build the tables and print them (a rich table each, or `output_format` on stdout)."""
    with _stdout_to_stderr():
        from tasrp.report.build import ReportRequestError, build_tables
    try:
        with _database_errors(db):
            built, last_build = build_tables(
                db, tables, training_scenario=training_scenario, experiments=experiments
            )
    except ReportRequestError as err:
        _fail(str(err), EXIT_BAD_INPUT)
    if output_format is None:
        console = _console()
        for item in built:
            print_table(console, item)
        console.print(
            f"{last_build['database']}: {last_build['done_runs']} done runs; training budget "
            f"{last_build['budget']}. Nothing written; --out DIR writes the files.",
            style="dim", highlight=False,
        )
        return
    typer.echo(format_tables(built, output_format), nl=False)


def format_tables(built: list[Any], output_format: TableFormat) -> str:
    """The tables (tasrp.report.table_types.ReportTable) as one text in `output_format`: md,
    tex and csv one after the other (a blank line between), json one object by name."""
    from tasrp.report import table_writers as tw

    if output_format is TableFormat.json:
        documents = {
            item.name: {
                "caption": item.caption,
                "columns": list(item.display_columns),
                "rows": item.display.to_dict(orient="records"),
                "missing": [cell.describe() for cell in item.missing],
                "provenance": item.provenance.to_dict(),
            }
            for item in built
        }
        return json.dumps(documents, indent=2, default=str) + "\n"
    render = {
        TableFormat.md: tw.to_markdown,
        TableFormat.tex: tw.to_latex,
        TableFormat.csv: lambda item: item.frame.to_csv(index=False),
    }[output_format]
    return "\n".join(render(item) for item in built)


def print_table(console: Any, item: Any) -> None:
    """One ReportTable as a rich table: every display column but the long `missing` text,
    MISSING cells dim; then the missing cells counted per grid that fills them and the
    provenance."""
    from collections import Counter

    from rich.table import Table

    from tasrp.report.table_types import MISSING

    columns = [c for c in item.display_columns if c != "missing"]
    shown = Table(title=item.caption, title_justify="left", show_lines=False)
    for column in columns:
        shown.add_column(column, overflow="fold", style="bold" if column == "ours" else None)
    for row in item.display.itertuples(index=False):
        values = dict(zip(item.display_columns, row, strict=True))
        shown.add_row(*(
            f"[dim]{value}[/dim]" if str(value).startswith(MISSING) else str(value)
            for value in (values[c] for c in columns)
        ))
    console.print(shown)
    if item.missing:
        grids = Counter(cell.grid for cell in item.missing)
        console.print(
            f"{len(item.missing)} cells MISSING; fill with "
            + ", ".join(f"{grid} ({count})" for grid, count in grids.items()),
            style="dim", highlight=False,
        )
    provenance = item.provenance
    console.print(
        f"runs {len(provenance.run_ids)}; commits {', '.join(provenance.commits) or 'none'}; "
        f"devices {', '.join(provenance.devices) or 'none'}",
        style="dim", highlight=False,
    )


def _write_report(
    db: str, out: Path, tables: list[str], figures: list[str], all: bool,
    training_scenario: str | None, experiments: list[str],
) -> None:
    with _stdout_to_stderr():
        from tasrp.report.build import ReportRequestError, budget_lines, build_report
    try:
        with _database_errors(db):
            written = build_report(
                db, out, tables, figures, all, training_scenario=training_scenario,
                experiments=experiments,
            )
    except ReportRequestError as err:
        _fail(str(err), EXIT_BAD_INPUT)
    for path in written:
        typer.echo(str(path))
    index = json.loads((out / "index.json").read_text(encoding="utf-8"))
    gaps = sum(len(item["missing"]) for item in index["items"].values())
    last = index["last_build"]
    page = f"open {out / HTML_FILE} " if (out / HTML_FILE) in written else ""
    typer.echo(
        f"{len(written)} files in {out}/ ({gaps} missing cells or series, "
        f"{len(last['unfinished'])} runs not done); {page}"
        f"({out / 'README.md'} lists every file)",
        err=True,
    )
    for line in budget_lines(last):
        if line:
            typer.echo(line, err=True)


# --------------------------------------------------------------------------- check


def _load_baseline(path: Path) -> Baseline:
    from tasrp.report.gate import BaselineError, parse_baseline

    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        _fail(f"cannot read the baseline {path}: {err.strerror or err}", EXIT_BAD_INPUT)
    except ValueError as err:
        _fail(f"{path}: not valid JSON ({err})", EXIT_BAD_INPUT)
    try:
        return parse_baseline(raw)
    except BaselineError as err:
        _fail(f"{path}: malformed baseline: {err}", EXIT_BAD_INPUT)


def _tasrp_executable() -> list[str]:
    """The installed `tasrp` script beside this Python, else the same app via `-m`."""
    script = Path(sys.executable).with_name("tasrp")
    return [str(script)] if script.exists() else [sys.executable, "-m", "tasrp.cli"]


def run_smoke_grid(grid: Path, workdir: Path) -> str:
    """Run `tasrp run GRID --db <workdir>/smoke.db` (the platform's real entry point) in a
    subprocess; returns the database path. Exits 1 with the output's tail on failure."""
    database = workdir / "smoke.db"
    command = [
        *_tasrp_executable(), "run", str(grid), "--db", str(database),
        "--checkpoints", str(workdir / "checkpoints"), "--log-dir", str(workdir / "logs"),
    ]
    typer.echo(f"running the smoke grid: {' '.join(command)}", err=True)
    env = {**os.environ, "TASRP_DB": str(database)}
    done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        tail = (done.stdout + done.stderr).strip().splitlines()[-_SMOKE_TAIL_LINES:]
        _fail(
            f"the smoke grid did not finish (exit {done.returncode}):\n  " + "\n  ".join(tail)
        )
    return str(database)


def _status_style(status: str) -> str:
    return {"pass": "green", "fail": "bold red", "missing": "bold yellow"}[status]


def print_comparisons(comparisons: list[Comparison], title: str) -> None:
    """Every compared metric as a rich table, then a one-line verdict."""
    from rich.table import Table

    table = Table(title=title)
    for header in ("algorithm", "scenario", "noise", "eval", "metric", "baseline", "current",
                   "delta", "allowed", "status", "note"):
        table.add_column(header, no_wrap=header != "note")
    for c in comparisons:
        current = "n/a" if c.status == "missing" else f"{c.current:.4g}"
        delta = "n/a" if c.status == "missing" else f"{c.delta:+.4g}"
        table.add_row(
            *c.key, c.metric, f"{c.baseline:.4g}", current, delta, c.allowed,
            f"[{_status_style(c.status)}]{c.status}[/]", c.note,
        )
    console = _console()
    console.print(table)
    counts = {s: sum(c.status == s for c in comparisons) for s in ("pass", "fail", "missing")}
    console.print(
        f"{len(comparisons)} compared: {counts['pass']} pass, {counts['fail']} fail, "
        f"{counts['missing']} missing",
        highlight=False,
    )


def _commit_of(runs: Any) -> str | None:
    commits = sorted(str(c) for c in runs["git_commit"].dropna().unique())
    return ",".join(commits) if commits else None


def _grid_of(runs: Any) -> str:
    specs = sorted({s for paths in runs["spec_paths"] for s in paths.split(", ") if s})
    return ", ".join(specs) if specs else "unknown"


def _write_baseline(path: Path, baseline: Baseline) -> None:
    """Write atomically (temp file + rename) so a reader never sees half a baseline."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(json.dumps(baseline.to_dict(), indent=2) + "\n", encoding="utf-8")
    temporary.replace(path)


def _update(path: Path, data: Any, grid: str | None) -> None:
    from tasrp.report.gate import baseline_changes, default_tolerances, make_baseline

    old = _load_baseline(path) if path.exists() else None
    done = data.done_runs
    new = make_baseline(
        data.evaluations,
        old.tolerances if old is not None else default_tolerances(),
        grid=grid or (old.grid if old is not None else _grid_of(done)),
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        commit=_commit_of(done),
    )
    if not new.entries:
        _fail(f"{data.database} holds no evaluations of done runs: nothing to write to {path}",
              EXIT_BAD_INPUT)
    changes = baseline_changes(old, new)
    if not changes:
        # Rewriting would only move `created`: an unchanged baseline stays byte-identical.
        typer.echo(f"{path}: no change in entries or tolerances from {data.database}; left as is")
        return
    typer.echo(f"{'updating' if old else 'creating'} {path} from {data.database}:")
    for line in changes:
        typer.echo(f"  {line}")
    _write_baseline(path, new)
    typer.echo(f"wrote {path} ({len(new.entries)} entries)")


def check_command(
    baseline: Annotated[
        Path,
        typer.Argument(
            metavar="BASELINE.json", help="Baseline file, e.g. registry/baselines/ci.json."
        ),
    ],
    db: Annotated[
        str | None,
        typer.Option(
            "--db", help="Database to check: a SQLAlchemy URL or SQLite path [default: tasrp.db]."
        ),
    ] = None,
    run_smoke: Annotated[
        bool,
        typer.Option(
            "--run-smoke",
            help="First run the smoke grid into a temporary database (`tasrp run`), check that.",
        ),
    ] = False,
    update: Annotated[
        bool,
        typer.Option(
            "--update",
            help="Write BASELINE.json from the database instead of checking (prints the changes).",
        ),
    ] = False,
    smoke_grid: Annotated[
        Path, typer.Option(help="The grid --run-smoke runs.")
    ] = SMOKE_GRID,
    experiment: Annotated[
        list[str] | None,
        typer.Option(
            "--experiment",
            "-e",
            help="Compare only the runs of this grid (repeatable) [default: every run].",
        ),
    ] = None,
) -> None:
    """Compare evaluation metrics with a versioned baseline: exit 1 on any regression.

    Keys are (algorithm, training scenario, noise, validation scenario), averaged over rounds
    and seeds; each metric has a direction and a largest allowed regression. A baseline key
    absent from the database, or a malformed baseline, exits 2.

    Example: tasrp check registry/baselines/ci.json --run-smoke

    Example: tasrp check registry/baselines/paper.json --db registry/results.db -e paper-main
    """
    with _stdout_to_stderr():
        from tasrp.config import TEST_PROTOCOL
        from tasrp.report.data import RunSelectionError, select_runs
        from tasrp.report.gate import compare, exit_code, format_key, unbaselined_keys

    if run_smoke and db is not None:
        _fail("--run-smoke checks a fresh temporary database; leave out --db", EXIT_BAD_INPUT)
    if not update and not baseline.exists():
        _fail(f"no baseline at {baseline}; create it deliberately with --update", EXIT_BAD_INPUT)
    reference = None if update else _load_baseline(baseline)
    with tempfile.TemporaryDirectory(prefix="tasrp-smoke-") as workdir:
        if run_smoke:
            if not smoke_grid.exists():
                _fail(f"no smoke grid at {smoke_grid}", EXIT_BAD_INPUT)
            target = run_smoke_grid(smoke_grid, Path(workdir))
        else:
            target = db or "tasrp.db"
        data = _read_data(target)
    try:
        data = select_runs(data, experiment or [])
    except RunSelectionError as err:
        _fail(str(err), EXIT_BAD_INPUT)
    data = data.for_protocol(TEST_PROTOCOL)  # baselines gate test-protocol results only
    if update:
        _update(baseline, data, str(smoke_grid) if run_smoke else None)
        return
    assert reference is not None
    comparisons = compare(reference, data.evaluations, data.runs)
    print_comparisons(comparisons, f"{baseline} vs {data.database}")
    for key in unbaselined_keys(reference, data.evaluations):
        typer.echo(f"not in the baseline (not compared): {format_key(key)}")
    for c in comparisons:
        if c.status == "missing":
            typer.echo(f"MISSING {format_key(c.key)} {c.metric}: {c.note}", err=True)
    code = exit_code(comparisons)
    if code:
        verdict = "baseline values missing from the database" if code == 2 else "regression"
        typer.echo(f"tasrp check: FAILED ({verdict})", err=True)
        raise typer.Exit(code)
    typer.echo("tasrp check: passed")
