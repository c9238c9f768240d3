"""A grid's state between device commands (issue 7): the results database and the
checkpoints of unfinished runs, packed into one file under $OUT and carried into the next.

    python scripts/device_state.py unpack .device_state/paper-main/state.tar.gz /tmp/tasrp-work
    python scripts/device_state.py pack /tmp/tasrp-work $OUT/state-paper-main.tar.gz

The work folder has the same path in every command, so the artifact paths the workers
recorded stay valid. Packing keeps the database (with its WAL folded in), every file of
unfinished runs (their `latest.msgpack` resumes them) and the trajectory files of done runs;
it drops the final training states of done runs (9 MB each at 1,024 envs, not needed to
resume, report or merge), so the state stays inside the device tool's 16 MiB per file.
"""

from __future__ import annotations

import argparse
import sqlite3
import tarfile
from pathlib import Path

DB_NAME = "tasrp.db"
CHECKPOINTS = "checkpoints"
FINAL_STATE = "latest.msgpack"


def done_hashes(db_path: Path) -> set[str]:
    with sqlite3.connect(db_path) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        rows = connection.execute("SELECT config_hash FROM runs WHERE status = 'done'")
        return {row[0] for row in rows}


def pack(work: Path, archive: Path) -> list[str]:
    """Write `archive` (tar.gz) from `work`; returns the member names."""
    db_path = work / DB_NAME
    if not db_path.is_file():
        raise SystemExit(f"no database at {db_path}: nothing ran")
    done = done_hashes(db_path)
    members = [DB_NAME]
    for path in sorted((work / CHECKPOINTS).glob("*/*")):
        if path.parent.name in done and path.name == FINAL_STATE:
            continue
        members.append(str(path.relative_to(work)))
    archive.parent.mkdir(parents=True, exist_ok=True)
    partial = archive.with_name(archive.name + ".partial")
    with tarfile.open(partial, "w:gz") as tar:
        for name in members:
            tar.add(work / name, arcname=name)
    partial.replace(archive)
    return members


def unpack(archive: Path, work: Path) -> list[str]:
    """Extract `archive` into `work` (only regular files with safe relative names)."""
    work.mkdir(parents=True, exist_ok=True)
    with tarfile.open(archive) as tar:
        tar.extractall(work, filter="data")
        return tar.getnames()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    pack_parser = sub.add_parser("pack", help="work folder -> archive")
    pack_parser.add_argument("work", type=Path)
    pack_parser.add_argument("archive", type=Path)
    unpack_parser = sub.add_parser("unpack", help="archive -> work folder")
    unpack_parser.add_argument("archive", type=Path)
    unpack_parser.add_argument("work", type=Path)
    args = parser.parse_args()
    if args.command == "pack":
        members = pack(args.work, args.archive)
        size = args.archive.stat().st_size
        print(f"packed {len(members)} files into {args.archive} ({size:,} B)")
    else:
        members = unpack(args.archive, args.work)
        print(f"unpacked {len(members)} files into {args.work}")


if __name__ == "__main__":
    main()
