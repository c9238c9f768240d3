"""The device scripts (scripts/device_state.py, device_cache.py, device_tree.py and
slice_progress.py) loaded once, for the tests of what travels between device commands and
what a slice did."""

from __future__ import annotations

from entrypoint import load_script

device_state = load_script("device_state")
device_cache = load_script("device_cache")
device_tree = load_script("device_tree")
slice_progress = load_script("slice_progress")
