"""A grid's state between device commands (issue 7): the results database and the
checkpoints of unfinished runs, packed into one file under $OUT and carried into the next.

    python scripts/device_state.py unpack .device_state/paper/state.tar.gz /tmp/tasrp-work
    python scripts/device_state.py pack /tmp/tasrp-work $OUT/state-paper.tar.gz
    python scripts/device_state.py join <files_at>/state-paper.tar.gz \
        .device_state/paper/state.tar.gz
    python scripts/device_state.py prune .device_state/paper/state.tar.gz registry/results.db

The work folder has the same path in every command, so the artifact paths the workers
recorded stay valid. Packing keeps the database (with its WAL folded in), the
`latest.msgpack` of unfinished runs (their state without the env state: it resumes them)
and the trajectory and policy files of done runs. It drops every `envs.msgpack` (an
unfinished run's env state; the next slice resets those envs, `tasrp.training.train.Trainer.resume`,
so the run differs from an uninterrupted one only in the episodes cut at the slice boundary)
and the final training states of done runs (not needed to resume, report or merge). The
sizes behind that choice (docs/BENCHMARKS.md "checkpoint_size_cpu", paper config, 1,024
envs): a TASRP run's checkpoint packs to 4.14 MB, 1.40 MB of it the env state, so without it
14 runs in flight fit the 39.6 MB the carry leaves beside the (trimmed) wheels and the tree
instead of 9; the rest (parameters and Adam moments, 2.74 MB) is incompressible floats.
Once merged (scripts/device_collect.sh), `prune` drops the files of the runs that are done in
the database merged into: they are in registry/artifacts now, and a state shared by grids
(`paper`) would otherwise carry every finished run's policy and trajectories to the device
again in every command. The runs' rows stay in the work database; `tasrp db merge` leaves a
run without its files alone when it is done in the target, and refuses it anywhere else.
An archive larger than PART_BYTES (the device returns at most 16 MiB per file) is written
as `<archive>.part00`, `.part01`, ... instead, and `join` puts the parts back together here.
"""

from __future__ import annotations

import argparse
import sqlite3
import tarfile
import tempfile
from pathlib import Path

DB_NAME = "tasrp.db"
CHECKPOINTS = "checkpoints"
FINAL_STATE = "latest.msgpack"  # tasrp.training.job.CHECKPOINT_NAME
ENV_STATE = "envs.msgpack"  # tasrp.training.job.ENVS_NAME
PART_BYTES = 15 * 2**20  # under the 16 MiB the device returns per file
RETURN_BYTES = 64 * 2**20  # what the device returns in all


DONE_RUNS = "SELECT config_hash FROM runs WHERE status = 'done'"


def done_hashes(db_path: Path) -> set[str]:
    """The done runs of a work database, its WAL folded in first (it is packed next)."""
    with sqlite3.connect(db_path) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        return {row[0] for row in connection.execute(DONE_RUNS)}


def merged_hashes(db_path: Path) -> set[str]:
    """The done runs of a database that states are merged into, opened read-only."""
    if not db_path.is_file():
        raise SystemExit(f"no database at {db_path}")
    connection = sqlite3.connect(f"{db_path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return {row[0] for row in connection.execute(DONE_RUNS)}
    finally:
        connection.close()


def pack(work: Path, archive: Path, part_bytes: int = PART_BYTES) -> list[str]:
    """Write `archive` (tar.gz) from `work`, in parts when it is larger than `part_bytes`;
    returns the member names."""
    db_path = work / DB_NAME
    if not db_path.is_file():
        raise SystemExit(f"no database at {db_path}: nothing ran")
    done = done_hashes(db_path)
    members = [DB_NAME]
    for path in sorted((work / CHECKPOINTS).glob("*/*")):
        if path.name == ENV_STATE or (path.parent.name in done and path.name == FINAL_STATE):
            continue
        members.append(str(path.relative_to(work)))
    archive.parent.mkdir(parents=True, exist_ok=True)
    for stale in [archive, *part_paths(archive)]:  # a pack never mixes with an older one
        stale.unlink(missing_ok=True)
    partial = archive.with_name(archive.name + ".partial")
    with tarfile.open(partial, "w:gz") as tar:
        for name in members:
            tar.add(work / name, arcname=name)
    if partial.stat().st_size <= part_bytes:
        partial.replace(archive)
    else:
        split(partial, archive, part_bytes)
    return members


def part_paths(archive: Path) -> list[Path]:
    """The parts written for `archive`, in order (empty when it was written whole)."""
    return sorted(archive.parent.glob(archive.name + ".part[0-9][0-9]"))


def split(source: Path, archive: Path, part_bytes: int) -> list[Path]:
    """Cut `source` into `<archive>.partNN` files of at most `part_bytes` and remove it."""
    count = -(-source.stat().st_size // part_bytes)
    if count > 100:
        raise SystemExit(f"{source} needs {count} parts of {part_bytes:,} B; at most 100 are named")
    parts = []
    with source.open("rb") as whole:
        while chunk := whole.read(part_bytes):
            part = archive.with_name(f"{archive.name}.part{len(parts):02d}")
            part.write_bytes(chunk)
            parts.append(part)
    source.unlink()
    return parts


def join(archive: Path, destination: Path) -> int:
    """Write `archive`, or its parts joined in order, to `destination`; returns its size."""
    sources = [archive] if archive.is_file() else part_paths(archive)
    if not sources:
        raise SystemExit(f"neither {archive} nor its parts ({archive.name}.part00, ...) exist")
    destination.parent.mkdir(parents=True, exist_ok=True)
    partial = destination.with_name(destination.name + ".partial")
    with partial.open("wb") as out:
        for source in sources:
            out.write(source.read_bytes())
    partial.replace(destination)
    return destination.stat().st_size


def prune(archive: Path, merged_db: Path) -> list[str]:
    """Rewrite `archive` without the checkpoint files of its runs that are done both in it
    and in `merged_db`; returns the names dropped. Unfinished runs keep their checkpoints.
    With nothing to drop the archive is left as it is (a rewrite would differ in gzip's
    timestamp alone, a new copy of the state in git's history)."""
    merged = merged_hashes(merged_db)
    with tempfile.TemporaryDirectory() as scratch:
        with tarfile.open(archive) as tar:
            tar.extract(DB_NAME, scratch, filter="data")
            names = tar.getnames()
        done = done_hashes(Path(scratch) / DB_NAME) & merged
    dropped = [name for name in names if _run_file_of(name, done)]
    if not dropped:
        return []
    partial = archive.with_name(archive.name + ".partial")
    with tarfile.open(archive) as source, tarfile.open(partial, "w:gz") as pruned:
        for member in source.getmembers():
            if member.isfile() and not _run_file_of(member.name, done):
                pruned.addfile(member, source.extractfile(member))
    partial.replace(archive)
    return dropped


def _run_file_of(name: str, hashes: set[str]) -> bool:
    """`name` is a file in the checkpoint folder of one of the runs `hashes`."""
    parts = Path(name).parts
    return len(parts) == 3 and parts[0] == CHECKPOINTS and parts[1] in hashes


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
    prune_parser = sub.add_parser("prune", help="drop the files of runs done in a database")
    prune_parser.add_argument("archive", type=Path)
    prune_parser.add_argument("merged_db", type=Path)
    join_parser = sub.add_parser("join", help="archive or its parts -> one archive")
    join_parser.add_argument("archive", type=Path)
    join_parser.add_argument("destination", type=Path)
    args = parser.parse_args()
    if args.command == "pack":
        members = pack(args.work, args.archive)
        files = part_paths(args.archive) or [args.archive]
        size = sum(f.stat().st_size for f in files)
        print(f"packed {len(members)} files into {len(files)} file(s) {files[0]}... ({size:,} B)")
        if size > RETURN_BYTES:
            print(f"warning: {size:,} B is more than the device returns in all "
                  f"({RETURN_BYTES:,} B); this slice's state will not come back")
    elif args.command == "prune":
        before = args.archive.stat().st_size
        dropped = prune(args.archive, args.merged_db)
        runs = len({Path(name).parts[1] for name in dropped})
        print(f"pruned {len(dropped)} files of {runs} merged run(s) from {args.archive} "
              f"({before:,} -> {args.archive.stat().st_size:,} B)")
    elif args.command == "join":
        size = join(args.archive, args.destination)
        print(f"joined {args.archive} into {args.destination} ({size:,} B)")
    else:
        members = unpack(args.archive, args.work)
        print(f"unpacked {len(members)} files into {args.work}")


if __name__ == "__main__":
    main()
