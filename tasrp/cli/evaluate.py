"""`tasrp evaluate`: re-evaluate a finished run's stored policy (never writes the database)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from tasrp.cli.common import (
    EXIT_BAD_INPUT,
    DbOption,
    JsonOption,
    fail,
    open_db,
    print_json,
    rich_console,
    stdout_to_stderr,
)

if TYPE_CHECKING:
    from tasrp.platform.reevaluate import Reevaluation

OUT_SUFFIXES = (".csv", ".json")
# The table's metric columns (every metric is in --json and --out).
SHOWN = (
    ("success_rate", "success"), ("obstacle_crash_rate", "obstacle"),
    ("boundary_crash_rate", "boundary"), ("inter_uav_collisions", "collisions"),
    ("mean_return", "return"),
)


def evaluate(
    run_ref: Annotated[str, typer.Argument(metavar="RUN", help="Run id or config-hash prefix.")],
    db: DbOption = "tasrp.db",
    rounds: Annotated[int | None, typer.Option(help="Rounds per scenario [default: the run's].")]
    = None,
    instances: Annotated[
        int | None, typer.Option(help="Episodes per round [default: the run's].")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Evaluation seed [default: the run's].")] = None,
    scenario: Annotated[
        list[str] | None,
        typer.Option(help="A validation scenario (random, blocking, gate); repeat for more "
                     "[default: the run's]."),
    ] = None,
    protocol: Annotated[
        str | None, typer.Option(help="test or validation [default: the run's].")
    ] = None,
    as_json: JsonOption = False,
    out: Annotated[
        Path | None, typer.Option(help="Also write the rows to FILE.csv or FILE.json.")
    ] = None,
) -> None:
    """Re-evaluate RUN's stored policy on this machine's device (CPU or GPU) and show each
    round beside the run's recorded one where they are the same episodes (same protocol,
    seed and instances), else why not. The database is only read. A merged run's policy
    path is relative: run from the folder the merge ran from.

    Example: tasrp evaluate 3 --db registry/results.db --rounds 1 --instances 64

    Example: tasrp evaluate 5f2a9c --scenario gate --protocol validation --out gate.csv
    """
    if out is not None and out.suffix not in OUT_SUFFIXES:
        fail(f"--out {out}: give a file ending in {' or '.join(OUT_SUFFIXES)}", EXIT_BAD_INPUT)
    from tasrp.platform.reevaluate import ReevaluationError, evaluation_protocol, find_policy

    database = open_db(db)
    try:
        found = find_policy(database, run_ref, Path.cwd())
        asked = evaluation_protocol(
            found.config, rounds=rounds, instances=instances, seed=seed,
            scenarios=tuple(scenario) if scenario else None, protocol=protocol,
        )
    except ReevaluationError as err:
        fail(str(err), EXIT_BAD_INPUT)
    finally:
        database.close()
    with stdout_to_stderr():
        import jax

        from tasrp.platform.reevaluate import reevaluate

        try:
            result = reevaluate(found, asked)
        except ReevaluationError as err:
            fail(str(err), EXIT_BAD_INPUT)
        device = jax.devices()[0].device_kind
    document = _document(result, device)
    if out is not None:
        _write(out, document)
    if as_json:
        print_json(document)
    else:
        _print_table(document)


def _document(result: Reevaluation, device: str) -> dict[str, Any]:
    run = result.run
    return {
        "run_id": run.run_id,
        "config_hash": run.config_hash,
        "algorithm": run.config.algorithm,
        "policy": str(run.policy_path),
        "device": device,
        "protocol": dataclasses.asdict(result.protocol),
        "run_protocol": dataclasses.asdict(run.config.eval),
        "rows": result.rows,
    }


def _write(out: Path, document: dict[str, Any]) -> None:
    from tasrp.platform.export import write_csv
    from tasrp.platform.reevaluate import METRICS

    with out.open("w", newline="") as handle:
        if out.suffix == ".json":
            json.dump(document, handle, indent=1)
            handle.write("\n")
            count = len(document["rows"])
        else:
            protocol = document["protocol"]
            flat = [
                {"run_id": document["run_id"], "protocol": protocol["protocol"],
                 "seed": protocol["seed"]}
                | {k: v for k, v in row.items() if k != "recorded"}
                | {f"recorded_{m}": (row["recorded"] or {}).get(m) for m in METRICS}
                for row in document["rows"]
            ]
            columns = [
                "run_id", "protocol", "seed", "scenario", "round", "instances", *METRICS,
                *(f"recorded_{m}" for m in METRICS), "comparison",
            ]
            count = write_csv(flat, handle, columns)
    typer.echo(f"{count} re-evaluated rounds -> {out}", err=True)


def _print_table(document: dict[str, Any]) -> None:
    from rich.table import Table

    protocol = document["protocol"]
    table = Table(
        title=f"run {document['run_id']} ({document['algorithm']}, "
        f"{document['config_hash'][:12]}) re-evaluated on {document['device']}: "
        f"{protocol['protocol']} protocol, seed {protocol['seed']}, "
        f"{protocol['instances']} instances a round"
    )
    for header in ("scenario", "round", *(label for _, label in SHOWN), "against the record"):
        table.add_column(header, no_wrap=header != "against the record")
    for row in document["rows"]:
        table.add_row(
            row["scenario"], str(row["round"]),
            *(_shown(row[metric]) for metric, _ in SHOWN), row["comparison"],
        )
    rich_console().print(table)


def _shown(value: Any) -> str:
    return "-" if value is None else f"{value:.4g}" if isinstance(value, float) else str(value)
