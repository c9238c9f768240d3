"""The repository's paths, and the real `tasrp` console script run as a user would (tests
of the CLI, the platform end to end and the Ray executor)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TASRP = ROOT / ".venv" / "bin" / "tasrp"
# The tiny grid the suite trains once (conftest.smoke_run) and that CLI tests edit copies of.
SMOKE_GRID = ROOT / "experiments" / "smoke.yaml"


def cli_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """This environment on the CPU, without a database or checkpoint folder inherited from
    the shell, then `extra`."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("TASRP_DB", None)
    env.pop("TASRP_CHECKPOINTS", None)
    return {**env, **(extra or {})}


def run_tasrp(
    *args: str, cwd: Path, timeout: float = 120.0, extra_env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """`tasrp ARGS` in `cwd` under `cli_env(extra_env)`."""
    return subprocess.run(
        [str(TASRP), *args], cwd=cwd, env=cli_env(extra_env), capture_output=True, text=True,
        timeout=timeout,
    )
