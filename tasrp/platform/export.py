"""Results written out of the database (for `tasrp export`, `runs show`): a run's details
shaped from its stored rows, and rows as CSV or JSON. The reads are
`tasrp.store.export_queries`.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from typing import IO, Any

from tasrp.store.database import Database
from tasrp.store.export_queries import RUN_COLUMNS, run_record

# The evaluation metrics whose per-scenario means `run_details` shows.
SUMMARY_METRICS = (
    "success_rate", "obstacle_crash_rate", "boundary_crash_rate", "inter_uav_collisions",
)


def run_details(db: Database, run_id: int) -> dict[str, Any]:
    """Everything stored about a run: columns, provenance, experiments, result summaries."""
    record = run_record(db, run_id)
    run = record["run"]
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for evaluation in record["evaluations"]:
        by_scenario.setdefault(evaluation["scenario"], []).append(evaluation)
    curve_points: dict[str, int] = {}
    for metric, _step in record["curve_steps"]:
        curve_points[metric] = curve_points.get(metric, 0) + 1
    return {
        **{column: run[column] for column in RUN_COLUMNS},
        "package_versions": run["package_versions"],
        "config": json.loads(run["config_json"]),
        "experiments": record["experiments"],
        "evaluation_means": {
            scenario: {
                "rounds": len(rows),
                **{
                    metric: sum(r[metric] for r in rows) / len(rows)
                    for metric in SUMMARY_METRICS
                },
            }
            for scenario, rows in by_scenario.items()
        },
        "curve_points": curve_points,
        "artifacts": record["artifacts"],
        "attempts": record["attempts"],
    }


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, dict | list) else value


def write_csv(rows: Iterable[dict[str, Any]], out: IO[str], columns: Iterable[str]) -> int:
    """Rows as CSV (nested values as JSON text); returns the number of rows written."""
    rows = list(rows)
    writer = csv.DictWriter(out, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(v) for k, v in row.items()})
    return len(rows)


def write_json(rows: Iterable[dict[str, Any]], out: IO[str]) -> int:
    """Rows as one JSON array; returns the number of rows written."""
    rows = list(rows)
    json.dump(rows, out, indent=1)
    out.write("\n")
    return len(rows)
