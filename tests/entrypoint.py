"""The repository's paths, its scripts loaded as modules, and the real `tasrp` console
script run as a user would (tests of the CLI, the platform end to end and the Ray
executor)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent
TASRP = ROOT / ".venv" / "bin" / "tasrp"
# The tiny grid the suite trains once (conftest.smoke_run) and that CLI tests edit copies of.
SMOKE_GRID = ROOT / "experiments" / "smoke.yaml"


def load_script(name: str) -> ModuleType:
    """scripts/<name>.py as a module (the scripts are not part of the package). scripts/ is
    put on sys.path, as running a script puts its own folder, so that scripts import each
    other's helpers as they do when run."""
    scripts = str(ROOT / "scripts")
    if scripts not in sys.path:
        sys.path.insert(0, scripts)
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # a dataclass resolves its annotations through its module
    spec.loader.exec_module(module)
    return module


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
