"""Which grid specs a results database holds as their files say, and which have done runs
(scripts/device_collect.sh decides from these what to queue again and what to report).

    python scripts/registry_grids.py stale registry/results.db experiments/paper-*.yaml
    python scripts/registry_grids.py done registry/results.db experiments/paper-*.yaml

`stale` prints, a line each, the spec files whose experiment the database holds under
another spec (its `spec_yaml` is not the file's text); `done` prints the names of the grids
held under their file's spec with at least one done run. The database is opened read-only.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

import yaml


def _held_spec(connection: sqlite3.Connection, name: str) -> str | None:
    row = connection.execute("SELECT spec_yaml FROM experiments WHERE name = ?", (name,)).fetchone()
    return None if row is None else row[0]


def _done_runs(connection: sqlite3.Connection, name: str) -> int:
    return connection.execute(
        "SELECT count(*) FROM runs JOIN experiment_runs ON runs.id = experiment_runs.run_id"
        " JOIN experiments ON experiments.id = experiment_runs.experiment_id"
        " WHERE experiments.name = ? AND runs.status = 'done'",
        (name,),
    ).fetchone()[0]


def grid_states(db: Path, specs: list[Path]) -> list[tuple[Path, str, str]]:
    """(spec file, grid name, 'absent' | 'stale' | 'current' | 'done') per file: not in the
    database, held under another spec, held under this one, and that with a done run."""
    if not db.is_file():
        raise FileNotFoundError(f"no database at {db}")
    states = []
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as connection:
        for spec in specs:
            text = spec.read_text()
            name = yaml.safe_load(text)["name"]
            held = _held_spec(connection, name)
            if held is None:
                state = "absent"
            elif held != text:
                state = "stale"
            else:
                state = "done" if _done_runs(connection, name) else "current"
            states.append((spec, name, state))
    return states


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("stale", "done"))
    parser.add_argument("db", type=Path)
    parser.add_argument("specs", type=Path, nargs="+")
    args = parser.parse_args()
    try:
        states = grid_states(args.db, args.specs)
    except (OSError, yaml.YAMLError, KeyError, TypeError, sqlite3.Error) as err:
        print(f"registry_grids.py: {err}", file=sys.stderr)
        sys.exit(2)
    for spec, name, state in states:
        if args.command == "stale" and state == "stale":
            print(spec)
        elif args.command == "done" and state == "done":
            print(name)


if __name__ == "__main__":
    main()
