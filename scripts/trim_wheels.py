"""Drop from the downloaded GPU wheels (.whl/, scripts/fetch_gpu_wheels.sh) the folders that
nothing here imports, so that the 64 MiB a device command carries keeps more room for the
state of runs in flight (docs/gpu.md).

Each rule names a wheel's distribution and the folder prefixes to leave out; the wheel is
rewritten in place (a temporary file, then os.replace) without those members and without
their lines in its RECORD, so pip installs it as a consistent wheel. A wheel that holds
none of them is left untouched.

    python scripts/trim_wheels.py .whl
"""

from __future__ import annotations

import argparse
import os
import tempfile
import zipfile
from pathlib import Path

# mujoco-mjx ships its test models and data (6.3 of its 7.3 MB compressed); the env, the
# training and the evaluation load none of them.
DROP = {"mujoco_mjx": ("mujoco/mjx/test_data/",)}


def _dropped(name: str, prefixes: tuple[str, ...]) -> bool:
    return name.startswith(prefixes)


def trim_wheel(wheel: Path, prefixes: tuple[str, ...]) -> int:
    """Rewrite `wheel` without the members under `prefixes`; returns how many were dropped."""
    with zipfile.ZipFile(wheel) as source:
        members = source.infolist()
        dropped = [m for m in members if _dropped(m.filename, prefixes)]
        if not dropped:
            return 0
        fd, tmp = tempfile.mkstemp(prefix=f".{wheel.name}.", suffix=".tmp", dir=wheel.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as target:
                for member in members:
                    if _dropped(member.filename, prefixes):
                        continue
                    data = source.read(member)
                    if member.filename.endswith(".dist-info/RECORD"):
                        lines = data.decode().splitlines(keepends=True)
                        kept = [line for line in lines if not _dropped(line, prefixes)]
                        data = "".join(kept).encode()
                    target.writestr(member, data)
            os.replace(tmp, wheel)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return len(dropped)


def trim_folder(folder: Path) -> list[tuple[str, int, int, int]]:
    """Trim every wheel of `folder` that a rule names; (file, members dropped, bytes before,
    bytes after) for each trimmed one."""
    trimmed = []
    for wheel in sorted(folder.glob("*.whl")):
        distribution = wheel.name.split("-", 1)[0].lower()
        if distribution not in DROP:
            continue
        before = wheel.stat().st_size
        count = trim_wheel(wheel, DROP[distribution])
        if count:
            trimmed.append((wheel.name, count, before, wheel.stat().st_size))
    return trimmed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    for name, count, before, after in trim_folder(args.folder):
        print(f"{name}: {count} files dropped, {before:,} -> {after:,} B")


if __name__ == "__main__":
    main()
