"""Trajectory files: one recorded evaluation episode (Figures 7 and 8), saved and loaded.

The evaluation (tasrp.training.evaluate) writes one file per validation scenario; the
report (tasrp.report.data) and `tasrp db merge` read them back. The format is an
uncompressed `.npz` of plain arrays, read with `allow_pickle=False` (docs/evaluation.md
"Trajectory files"): required `uav` `[T, 2, 3]`, `target` `[T, 3]`, `obstacles` `[M, 5]`
and `scenario`; `format`, `captured`, `outcome`, `action_dt`, `arena_radius` and
`arena_height` are checked or read where present (files written by hand or before they
existed may lack them).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tasrp.config import VALIDATION_SCENARIOS
from tasrp.contract import file_sha256

TRAJECTORY_FORMAT = "tasrp-trajectory-v1"
# The arrays every trajectory file must hold besides its `scenario`.
TRAJECTORY_KEYS = ("uav", "target", "obstacles")
_SHAPES = {"uav": "[T, 2, 3]", "target": "[T, 3]", "obstacles": "[M, 5]"}


class TrajectoryFileError(ValueError):
    """A trajectory file cannot be read: absent, changed, or lacking or misshaping arrays."""


@dataclass(frozen=True)
class Trajectory:
    """One evaluation episode, world frame, metres.

    uav_pos `[T, 2, 3]` and target_pos `[T, 3]` from the start (index 0) through the final
    step (T = actions + 1); obstacles `[M, 5]` rows (x, y, radius, height, active); outcome
    one of 'obstacle', 'boundary', 'collision', 'truncated' (a collision wins over a crash
    of the same step only in this label; the evaluation rows count every flag). The
    evaluation fills every field; a loaded file leaves None what it does not record.
    """

    scenario: str
    uav_pos: np.ndarray
    target_pos: np.ndarray
    obstacles: np.ndarray
    captured: bool | None = None
    outcome: str | None = None
    action_dt: float | None = None
    arena_radius: float | None = None
    arena_height: float | None = None


# The optional scalar entries: (file key, Trajectory field, how to read it).
_OPTIONAL: tuple[tuple[str, str, Any], ...] = (
    ("captured", "captured", bool),
    ("outcome", "outcome", str),
    ("action_dt", "action_dt", float),
    ("arena_radius", "arena_radius", float),
    ("arena_height", "arena_height", float),
)


def save_trajectory(path: str | os.PathLike[str], trajectory: Trajectory) -> Path:
    """Write `trajectory` as an uncompressed `.npz` of plain arrays (no pickled objects).

    Written to a temporary file in the same folder and renamed, so a reader never sees a
    half-written file. Fields that are None are not written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    arrays = {
        "format": np.asarray(TRAJECTORY_FORMAT),
        "scenario": np.asarray(trajectory.scenario),
        "uav": trajectory.uav_pos,
        "target": trajectory.target_pos,
        "obstacles": trajectory.obstacles,
    }
    for key, name, _ in _OPTIONAL:
        if (value := getattr(trajectory, name)) is not None:
            arrays[key] = np.asarray(value)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_trajectory(path: str | os.PathLike[str], sha256: str | None = None) -> Trajectory:
    """Read a trajectory file (with `allow_pickle=False`), checked against `sha256` if given.

    The arrays come back as float64. Raises TrajectoryFileError naming the file and every
    missing or malformed entry.
    """
    path = Path(path)
    if not path.is_file():
        raise TrajectoryFileError(f"{path}: file not found")
    if sha256 is not None and file_sha256(path) != sha256:
        raise TrajectoryFileError(f"{path}: sha256 differs from the one recorded with the run")
    try:
        with np.load(path, allow_pickle=False) as npz:
            stored = {key: npz[key] for key in npz.files}
    except (OSError, ValueError) as err:
        raise TrajectoryFileError(f"{path}: not a readable .npz ({err})") from None
    required = (*TRAJECTORY_KEYS, "scenario")
    absent = [key for key in required if key not in stored]
    if absent:
        raise TrajectoryFileError(
            f"{path}: missing keys {absent}; found {sorted(stored)}; a trajectory artifact "
            f"needs {list(required)}"
        )
    arrays = {key: np.asarray(stored[key], dtype=float) for key in TRAJECTORY_KEYS}
    shapes_ok = {
        "uav": arrays["uav"].ndim == 3 and arrays["uav"].shape[1:] == (2, 3),
        "target": arrays["target"].ndim == 2 and arrays["target"].shape[1] == 3,
        "obstacles": arrays["obstacles"].ndim == 2 and arrays["obstacles"].shape[1] == 5,
    }
    bad = [f"{k} {arrays[k].shape} (want {_SHAPES[k]})" for k, ok in shapes_ok.items() if not ok]
    if arrays["uav"].shape[0] != arrays["target"].shape[0]:
        bad.append(f"uav and target lengths differ ({arrays['uav'].shape[0]} vs "
                   f"{arrays['target'].shape[0]})")
    if not arrays["uav"].shape[0]:
        bad.append("no time steps")
    scenario = str(np.asarray(stored["scenario"]).item())
    if scenario not in VALIDATION_SCENARIOS:
        bad.append(f"scenario {scenario!r} (want one of {list(VALIDATION_SCENARIOS)})")
    if "format" in stored and str(stored["format"].item()) != TRAJECTORY_FORMAT:
        bad.append(f"format {str(stored['format'].item())!r} (want {TRAJECTORY_FORMAT!r})")
    if bad:
        raise TrajectoryFileError(f"{path}: malformed entries: {'; '.join(bad)}")
    recorded = {name: read(stored[key].item()) for key, name, read in _OPTIONAL if key in stored}
    return Trajectory(
        scenario=scenario,
        uav_pos=arrays["uav"],
        target_pos=arrays["target"],
        obstacles=arrays["obstacles"],
        **recorded,
    )
