"""Reproducibility capture for a run: code version, packages, Python, device.

Stored with each attempt (tasrp.platform.queue.record_provenance). The git commit comes from
TASRP_GIT_COMMIT and TASRP_GIT_DIRTY where they are set (a Docker image's build arguments;
scripts/gpu.sh on the GPU machine, whose copy of the tree may carry a stale .git), else from
the checkout the package was imported from.
"""

from __future__ import annotations

import os
import platform
import subprocess
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

# The distributions whose versions decide what a run computes.
TRACKED_PACKAGES = (
    "tasrp",
    "jax",
    "jaxlib",
    "jax-cuda12-plugin",
    "jax-cuda12-pjrt",
    "brax",
    "mujoco",
    "mujoco-mjx",
    "flax",
    "optax",
    "orbax-checkpoint",
    "numpy",
    "scipy",
    "sqlalchemy",
)
# What decides the code that runs; other untracked files in the checkout do not.
_CODE_PATHS = ("tasrp", "pyproject.toml")
_SOURCE_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Provenance:
    """Where and with what a run attempt executes."""

    git_commit: str | None
    git_dirty: bool | None
    python_version: str
    package_versions: dict[str, str] = field(default_factory=dict)
    device_kind: str | None = None  # jax platform: cpu, gpu, tpu
    device_name: str | None = None  # e.g. "NVIDIA H100 80GB HBM3 x1"

    def as_columns(self) -> dict[str, Any]:
        return asdict(self)


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(_SOURCE_ROOT), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def git_state() -> tuple[str | None, bool | None]:
    """(commit, dirty): TASRP_GIT_COMMIT / TASRP_GIT_DIRTY when the commit is set, else the
    checkout holding this package, else (None, None).

    Dirty means tracked or untracked changes under tasrp/ or pyproject.toml.
    """
    declared = os.environ.get("TASRP_GIT_COMMIT") or None  # empty: not recorded at build time
    if declared is not None:
        dirty = os.environ.get("TASRP_GIT_DIRTY") or None
        return declared, None if dirty is None else dirty == "1"
    commit = _git("rev-parse", "HEAD")
    if commit is not None:
        changes = _git("status", "--porcelain", "--", *_CODE_PATHS)
        return commit.strip(), None if changes is None else bool(changes.strip())
    return None, None


def package_versions(names: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str]:
    """Installed versions of `names` (absent distributions are left out)."""
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def jax_device() -> tuple[str, str]:
    """(platform, '<device kind> x<count>') of jax's default backend; imports jax."""
    import jax

    devices = jax.devices()
    return devices[0].platform, f"{devices[0].device_kind} x{len(devices)}"


def capture(with_device: bool = True) -> Provenance:
    """Everything above for this process (`with_device=False` skips importing jax)."""
    commit, dirty = git_state()
    kind, name = jax_device() if with_device else (None, None)
    return Provenance(
        git_commit=commit,
        git_dirty=dirty,
        python_version=platform.python_version(),
        package_versions=package_versions(),
        device_kind=kind,
        device_name=name,
    )
