"""JAX's compiled programs between device commands: a fresh machine's first slice loads the
batch's programs instead of compiling them again.

    python scripts/device_cache.py unpack --card "NVIDIA H200" .device_cache /tmp/jax-cache
    python scripts/device_cache.py pack --card "NVIDIA H200" /tmp/jax-cache $OUT
    python scripts/device_cache.py keep <files_at> .device_cache

`scripts/device_run.sh` unpacks the carried archive of the card it runs on into JAX's
persistent compilation cache ($JAX_COMPILATION_CACHE_DIR, set by scripts/gpu.sh) before the
grid's workers start, and packs the cache into $OUT after they stop; `keep` (run by
scripts/device_collect.sh) moves the returned archive into .device_cache/, which git ignores
and the device call carries (`carry [".whl", ".device_cache"]`). A compiled program is
specific to the card, so there is one archive per card name. JAX keys each entry by the
program, the compile options and flags, the jax version, the card and the cache folder's
own path (XLA's caches inside it are among the options), so every command uses gpu.sh's
/tmp/jax-cache. An entry of another key is never loaded: a stale or foreign entry costs
room, not correctness, and the program is compiled as it would be without the archive.
The archive holds the entries used last (the later of a file's access and modification
times: JAX reads an entry it loads and writes one it compiles; where the file system keeps
no access times, the newest written) that fit in LIMIT_BYTES, so that two cards' archives
fit the carry beside the wheels and a state in flight, and each fits one returned file.
"""

from __future__ import annotations

import argparse
import re
import shutil
import tarfile
from pathlib import Path

LIMIT_BYTES = 12 * 2**20
# JAX's LRU cache names an entry `<program>-<sha256>-cache` (jax._src.lru_cache).
ENTRY = re.compile(r"[A-Za-z0-9_.-]+-[0-9a-f]{64}-cache")
ARCHIVE_PREFIX = "jax-cache-"


def card_slug(card: str) -> str:
    """'NVIDIA H100 80GB HBM3' -> 'nvidia-h100-80gb-hbm3': the archive's name for a card."""
    slug = re.sub(r"[^a-z0-9]+", "-", card.lower()).strip("-")
    if not slug:
        raise SystemExit(f"device_cache: card name {card!r} has no letters or digits")
    return slug


def archive_name(card: str) -> str:
    return f"{ARCHIVE_PREFIX}{card_slug(card)}.tar"


def entries(cache: Path) -> list[Path]:
    """The cache's entries, the one used last first."""
    found = [p for p in cache.iterdir() if p.is_file() and ENTRY.fullmatch(p.name)]
    last_use = {p: max((stat := p.stat()).st_atime, stat.st_mtime) for p in found}
    return sorted(found, key=lambda p: (-last_use[p], p.name))


def pack(cache: Path, out: Path, card: str, limit: int = LIMIT_BYTES) -> tuple[int, int, int]:
    """Write `out/jax-cache-<card>.tar` with the entries of `cache` used last that fit in
    `limit` bytes (no archive when none does); returns (entries packed, bytes, entries left
    out)."""
    chosen, size, left_out = [], 0, 0
    for entry in entries(cache) if cache.is_dir() else []:
        entry_size = entry.stat().st_size
        if size + entry_size > limit:
            left_out += 1
            continue
        chosen.append(entry)
        size += entry_size
    if chosen:
        out.mkdir(parents=True, exist_ok=True)
        partial = out / (archive_name(card) + ".partial")
        with tarfile.open(partial, "w") as tar:  # entries are compressed by JAX already
            for entry in chosen:
                tar.add(entry, arcname=entry.name)
        partial.replace(out / archive_name(card))
    return len(chosen), size, left_out


def unpack(folder: Path, cache: Path, card: str) -> tuple[int, int]:
    """Extract `folder/jax-cache-<card>.tar` into `cache`, keeping the entries it already has
    (a warm machine's); returns (entries added, entries already there). Every member is
    checked before anything is written: a regular file named like a cache entry."""
    archive = folder / archive_name(card)
    if not archive.is_file():
        return 0, 0
    with tarfile.open(archive) as tar:
        members = tar.getmembers()
        for member in members:
            if not (member.isfile() and ENTRY.fullmatch(member.name)):
                raise SystemExit(f"device_cache: {archive} holds {member.name!r}, "
                                 "not a compilation cache entry; nothing unpacked")
        cache.mkdir(parents=True, exist_ok=True)
        new = [m for m in members if not (cache / m.name).exists()]
        for member in new:
            tar.extract(member, cache, filter="data")
    return len(new), len(members) - len(new)


def keep(files: Path, folder: Path) -> list[str]:
    """Move each returned `jax-cache-<card>.tar` of `files` to `folder/<same name>`; returns
    their names. The returned folder is read-only, so the archive is copied."""
    kept = []
    for archive in sorted(files.glob(f"{ARCHIVE_PREFIX}*.tar")):
        folder.mkdir(parents=True, exist_ok=True)
        partial = folder / (archive.name + ".partial")
        shutil.copyfile(archive, partial)
        partial.replace(folder / archive.name)
        kept.append(archive.name)
    return kept


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text, first, second in (
        ("pack", "cache -> $OUT/jax-cache-<card>.tar", "cache", "out"),
        ("unpack", "carried folder's jax-cache-<card>.tar -> cache", "folder", "cache"),
    ):
        command = sub.add_parser(name, help=help_text)
        command.add_argument("--card", required=True, help="the GPU's name, as nvidia-smi gives it")
        command.add_argument(first, type=Path)
        command.add_argument(second, type=Path)
    keep_parser = sub.add_parser("keep", help="a device reply's archives -> .device_cache")
    keep_parser.add_argument("files", type=Path)
    keep_parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    if args.command == "pack":
        count, size, left_out = pack(args.cache, args.out, args.card)
        print(f"compile cache: packed {count} entries ({size / 2**20:.1f} MiB) for {args.card}"
              + (f"; {left_out} left out (over {LIMIT_BYTES // 2**20} MiB)" if left_out else ""))
    elif args.command == "unpack":
        added, present = unpack(args.folder, args.cache, args.card)
        print(f"compile cache: {added} entries carried in for {args.card}"
              + (f", {present} already there" if present else ""))
    else:
        kept = keep(args.files, args.folder)
        print(f"compile cache: kept {', '.join(kept) or 'nothing'} in {args.folder}")


if __name__ == "__main__":
    main()
