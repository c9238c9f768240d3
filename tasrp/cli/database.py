"""`tasrp db upgrade`, `tasrp db current`, `tasrp db merge`: the database itself."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer

from tasrp.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    DbOption,
    JsonOption,
    MergePrefer,
    database_in_use,
    fail,
    open_db,
    print_json,
)

if TYPE_CHECKING:
    pass


def db_upgrade(db: DbOption = "tasrp.db", as_json: JsonOption = False) -> None:
    """Create the database or migrate its schema to the newest revision.

    Example: tasrp db upgrade --db postgresql+psycopg://tasrp@db-host/tasrp
    """
    from tasrp.store.database import head_revision, schema_revision

    database = open_db(db, create=True, upgrade=True)
    revision = schema_revision(database.engine)
    result = {"database": database.url, "revision": revision, "head": head_revision()}
    database.close()
    if as_json:
        print_json(result)
    else:
        typer.echo(f"{result['database']}: schema at revision {revision} (head)")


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
    database_in_use.append(db)
    path = sqlite_path(url)
    if path is not None and not path.exists():
        fail(f"no database at {path}", EXIT_BAD_INPUT)
    engine = create_database_engine(url)
    try:
        from tasrp.store.database import schema_revision

        revision = schema_revision(engine)
    finally:
        engine.dispose()
    result = {"database": redact_url(url), "revision": revision, "head": head_revision()}
    if as_json:
        print_json(result)
    else:
        typer.echo(f"{result['database']}: revision {revision}, this tasrp's head {result['head']}")


def db_merge(
    source: Annotated[str, typer.Argument(help="Database to read (a device session's).")],
    into: Annotated[str, typer.Option(help="Database to write.")] = "registry/results.db",
    source_checkpoints: Annotated[
        Path, typer.Option(help="The source's checkpoint folder (<config_hash>/ per run).")
    ] = Path("checkpoints"),
    artifacts: Annotated[
        Path, typer.Option(help="Where the merged runs' policy and trajectory files are copied.")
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
    """Copy the finished runs of SOURCE, with their curves, evaluations, trajectories and
    policies, into --into (created if missing). Runs already done there are left alone, so
    merging twice changes nothing, also from a source whose files of those runs were pruned
    (scripts/device_state.py prune). Artifact paths are stored relative to the current folder.
    The whole source is checked first: on any problem nothing is written (exit 2 for a
    bad source or a conflict, 1 for an unreadable one).

    Example: tasrp db merge /tmp/session/tasrp.db --source-checkpoints /tmp/session/checkpoints
    """
    from tasrp.platform.merge import MergeError, MergeRefusedError, merge_into, read_source
    from tasrp.store.database import database_url, sqlite_path

    def refuse(err: MergeError) -> NoReturn:
        fail(str(err), EXIT_BAD_INPUT if isinstance(err, MergeRefusedError) else EXIT_FAILED)

    source_db = open_db(source)
    try:
        plan = read_source(source_db, source_checkpoints, artifacts, Path.cwd())
    except MergeError as err:
        refuse(err)
    finally:
        source_db.close()
    pruned = plan.first_missing()  # a run without its files merges only where it is done
    target_file = sqlite_path(database_url(into))
    if pruned is not None and target_file is not None and not target_file.exists():
        refuse(MergeError(pruned))
    target_db = open_db(into, create=True, upgrade=True)  # created only once the source passed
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
        print_json(result)
    else:
        typer.echo(
            f"{result['merged']} run(s) merged into {result['target']}, "
            f"{result['already_there']} already there, {result['not_done']} not done left behind"
            + (f", {result['kept_target']} kept the target's results" if report.kept_target else "")
        )
