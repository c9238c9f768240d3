"""scripts/device_state.py loaded as a module (it is a script, not part of the package), for
the tests of the state packed between device commands."""

from __future__ import annotations

import importlib.util

from entrypoint import ROOT

_SCRIPT = ROOT / "scripts" / "device_state.py"
_spec = importlib.util.spec_from_file_location("device_state", _SCRIPT)
device_state = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(device_state)
