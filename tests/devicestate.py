"""The device scripts (scripts/device_state.py, device_cache.py, device_tree.py and
slice_progress.py) loaded as modules (they are scripts, not part of the package), for the
tests of what travels between device commands and what a slice did."""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType

from entrypoint import ROOT


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # a dataclass resolves its annotations through its module
    spec.loader.exec_module(module)
    return module


device_state = _script("device_state")
device_cache = _script("device_cache")
device_tree = _script("device_tree")
slice_progress = _script("slice_progress")
