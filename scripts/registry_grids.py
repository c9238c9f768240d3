"""Which grid specs a results database holds as their files say, and which have done runs
(scripts/device_collect.sh decides from these what to queue again and what to report).

    python scripts/registry_grids.py stale registry/results.db experiments/paper-*.yaml
    python scripts/registry_grids.py done registry/results.db experiments/paper-*.yaml

`stale` prints, a line each, the spec files whose experiment the database holds under
another spec (its `spec_yaml` is not the file's text); `done` prints the names of the grids
held under their file's spec with at least one done run. The database is only read
(its schema must be current).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError

from tasrp.platform.queue import experiment_id, status_counts
from tasrp.store.database import SchemaError, open_database
from tasrp.store.schema import Experiment


def grid_states(db: Path, specs: list[Path]) -> list[tuple[Path, str, str]]:
    """(spec file, grid name, 'absent' | 'stale' | 'current' | 'done') per file: not in the
    database, held under another spec, held under this one, and that with a done run."""
    database = open_database(db, upgrade=False, must_exist=True)
    try:
        states = []
        for spec in specs:
            text = spec.read_text()
            name = yaml.safe_load(text)["name"]
            with database.session(write=False) as session:
                held = session.scalar(select(Experiment.spec_yaml).where(Experiment.name == name))
            if held is None:
                state = "absent"
            elif held != text:
                state = "stale"
            else:
                done = status_counts(database, experiment_id(database, name))["done"]
                state = "done" if done else "current"
            states.append((spec, name, state))
        return states
    finally:
        database.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("stale", "done"))
    parser.add_argument("db", type=Path)
    parser.add_argument("specs", type=Path, nargs="+")
    args = parser.parse_args()
    try:
        states = grid_states(args.db, args.specs)
    except (OSError, yaml.YAMLError, KeyError, TypeError, SchemaError, SQLAlchemyError) as err:
        print(f"registry_grids.py: {err}", file=sys.stderr)
        sys.exit(2)
    for spec, name, state in states:
        if args.command == "stale" and state == "stale":
            print(spec)
        elif args.command == "done" and state == "done":
            print(name)


if __name__ == "__main__":
    main()
