"""What of the checkout travels to the device: the light view for device calls, the full one
for everything else, and the size a call would carry.

    python scripts/device_tree.py light   # before a device call
    python scripts/device_tree.py full    # after it, before merging (scripts/device_collect.sh)
    python scripts/device_tree.py size    # what a call from the light view carries, of 64 MiB
    python scripts/device_tree.py fit     # the same, after dropping compile caches that overflow it

The device tool copies the checkout's files (tracked, and untracked ones git does not ignore)
and the carried paths, 64 MiB in all. The results database, the merged runs' policies and
trajectories (registry/artifacts) and reports/ grow with every merged run and are never read
on the device (scripts/device_run.sh trains into its own work folder), so the light view
leaves them out of the working tree with git's sparse checkout: they stay tracked and
committed, `git status` stays clean, and `full` brings them back. The room that frees is
the room for the state of the runs in flight (docs/gpu.md "Long grids"). The compile
caches in .device_cache/ (scripts/device_cache.py) take only the room the state leaves:
`fit` drops the archive kept longest ago until the call fits, and the next slice of that card
compiles afresh.
"""

from __future__ import annotations

import argparse
import subprocess
from fnmatch import fnmatch
from pathlib import Path, PurePosixPath

ROOT = Path(__file__).resolve().parent.parent
# What the device never reads: folders, and the databases directly inside registry/.
HIDDEN_FOLDERS = ("registry/artifacts/", "reports/")
HIDDEN_DATABASES = "registry/*.db"
# git's non-cone sparse-checkout patterns: everything but the above.
LIGHT_VIEW = ["/*", *(f"!/{folder}" for folder in HIDDEN_FOLDERS), f"!/{HIDDEN_DATABASES}"]
CARRY_LIMIT = 64 * 2**20
WHEELS = ".whl"
CACHES = ".device_cache"  # ignored, carried: `carry [".whl", ".device_cache"]`


def git(*args: str) -> str:
    done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"git {' '.join(args)}: {done.stderr.strip().splitlines()[-1]}")
    return done.stdout


def light() -> None:
    git("sparse-checkout", "set", "--no-cone", *LIGHT_VIEW)


def full() -> None:
    git("sparse-checkout", "disable")


def travels(name: str) -> bool:
    """Whether a file of the checkout (a path relative to its root) is in the light view."""
    in_registry = PurePosixPath(name).parent == PurePosixPath("registry")
    hidden_database = in_registry and fnmatch(name, HIDDEN_DATABASES)
    return not (name.startswith(HIDDEN_FOLDERS) or hidden_database)


def carried_files(folder: str) -> list[Path]:
    """The files of a carried (ignored) folder of the checkout, the one written longest ago
    first."""
    files = [p for p in (ROOT / folder).glob("*") if p.is_file()]
    return sorted(files, key=lambda p: (p.stat().st_mtime, p.name))


def travelling_bytes() -> int:
    """The bytes a device call from the light view carries, whichever view is checked out:
    the files of the working tree (tracked, or untracked and not ignored), the wheels and the
    compile caches."""
    names = git("ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    files = [ROOT / n for n in names if n and travels(n) and (ROOT / n).is_file()]
    carried = carried_files(WHEELS) + carried_files(CACHES)
    return sum(p.stat().st_size for p in files + carried)


def fit() -> list[str]:
    """Remove compile caches, the one kept longest ago first, while the call would carry more
    than the limit; returns their names."""
    dropped, size = [], travelling_bytes()
    for archive in carried_files(CACHES):
        if size <= CARRY_LIMIT:
            break
        size -= archive.stat().st_size
        archive.unlink()
        dropped.append(archive.name)
    return dropped


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("view", choices=["light", "full", "size", "fit"])
    args = parser.parse_args()
    if args.view == "light":
        light()
    elif args.view == "full":
        full()
    elif args.view == "fit":
        for name in fit():
            print(f"dropped {CACHES}/{name}: the state needs its room (that card compiles afresh)")
    size = travelling_bytes()
    print(f"a device call from the light view carries {size / 2**20:.1f} MiB ({WHEELS}, "
          f"{CACHES} and the tree) of {CARRY_LIMIT // 2**20} MiB")
    if size > CARRY_LIMIT:
        print("warning: that is over the device's carry limit: run fewer runs in flight")


if __name__ == "__main__":
    main()
