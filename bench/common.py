"""Shared benchmark plumbing: provenance of a measurement and writing its JSON."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any


def provenance() -> dict[str, Any]:
    """Card, commit, date and versions of the run (the commit may come from TASRP_COMMIT
    on the GPU machine, where the tree travels without .git)."""
    import jax

    device = jax.devices()[0]
    commit = os.environ.get("TASRP_COMMIT")
    if not commit:
        try:
            commit = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
            ).stdout.strip()
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
            commit += "-dirty" if dirty else ""
        except (OSError, subprocess.CalledProcessError):
            commit = "unknown"
    return {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit,
        "device_kind": device.platform,
        "device": getattr(device, "device_kind", str(device)),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }


def peak_memory_mib() -> float | None:
    """Peak device memory in use so far in this process (MiB), where the backend reports it
    (GPU); None on the CPU. Sizes measured in ascending order make it the peak of the latest."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**20


def write_result(name: str, result: dict[str, Any]) -> Path:
    """Write `result` as JSON under $OUT (the device tool brings it back) or bench/results."""
    out = Path(os.environ.get("OUT", "bench/results"))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps(result, indent=2))
    rows = result.get("rows")
    print(path, json.dumps(rows[-1] if rows else result), flush=True)
    return path
