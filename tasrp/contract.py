"""The job contract: what a run's code (`tasrp.training.job.execute_batch`) gets from the
platform.

`execute_batch(configs: list[RunConfig], contexts: list[JobContext])` trains each run of a
batch, checkpoints into its `ctx.checkpoint_dir` (resuming from what is there), evaluates,
and writes through its `ctx`. It gives a run None only when the run is complete; when
`ctx.should_stop()` turns true it checkpoints and gives `JobStopped`. Every write is its
own short transaction and is idempotent by natural key, so a resumed attempt never
duplicates rows. This module is pure Python (no database, no jax) so the job's author can
import it anywhere.
"""

from __future__ import annotations

import hashlib
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from tasrp.config import VALIDATION_SCENARIOS

# The artifact kinds a run records through `JobContext.write_artifact`: its final checkpoint,
# its final evaluation policy (re-evaluated by `tasrp evaluate`), and one evaluation
# trajectory per validation scenario (read back by reports); `tasrp db merge` carries the
# policy and the trajectories.
CHECKPOINT_ARTIFACT = "checkpoint"
POLICY_ARTIFACT = "policy"
TRAJECTORY_ARTIFACT = "trajectory"
ARTIFACT_KINDS = (CHECKPOINT_ARTIFACT, POLICY_ARTIFACT, TRAJECTORY_ARTIFACT)

_HASH_CHUNK = 1 << 20


class LeaseLost(RuntimeError):  # noqa: N818 - the name the job contract uses
    """This worker no longer holds the run (its lease expired and another worker took it)."""


class JobStopped(RuntimeError):  # noqa: N818 - an event, like StopIteration
    """Raised by a job that stopped early because `should_stop()` was true (checkpoint saved)."""


@dataclass(frozen=True)
class EvaluationRow:
    """One validation round of a trained policy on one scenario (SPEC §6).

    Rates are shares of the round's `instances` episodes in [0, 1]; `inter_uav_collisions`
    is the round's count of collision events. `time_to_first_capture` (seconds, over the
    episodes that captured), `captured_share`, `mean_return` and `mean_cost` may be None
    where undefined; NaN is stored as None. `extras` holds any further JSON-able numbers.
    """

    scenario: str
    round: int
    instances: int
    success_rate: float
    obstacle_crash_rate: float
    boundary_crash_rate: float
    inter_uav_collisions: int
    time_to_first_capture: float | None = None
    captured_share: float | None = None
    mean_return: float | None = None
    mean_cost: float | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.scenario not in VALIDATION_SCENARIOS:
            raise ValueError(f"scenario {self.scenario!r} is not one of {VALIDATION_SCENARIOS}")
        for name, low in (("round", 0), ("instances", 1), ("inter_uav_collisions", 0)):
            value = getattr(self, name)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("success_rate", "obstacle_crash_rate", "boundary_crash_rate"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must be a share in [0, 1], got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("time_to_first_capture", "captured_share", "mean_return", "mean_cost"):
            object.__setattr__(self, name, finite_or_none(getattr(self, name), name))
        object.__setattr__(self, "extras", json_numbers(self.extras, "extras"))


def finite_or_none(value: Any, name: str) -> float | None:
    """A Python float, or None for None / NaN; infinities and non-numbers are refused."""
    if value is None:
        return None
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise ValueError(f"{name} must be a number or None, got {value!r}")
    value = float(value)
    if math.isnan(value):
        return None
    if math.isinf(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def json_numbers(value: Any, name: str) -> Any:
    """`value` with NumPy scalars turned into Python numbers and NaN into None."""
    if isinstance(value, dict):
        return {str(k): json_numbers(v, f"{name}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_numbers(v, f"{name}[]") for v in value]
    if value is None or isinstance(value, str | bool):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return finite_or_none(value, name)
    raise ValueError(f"{name} must hold JSON values (numbers, strings, lists), got {value!r}")


@runtime_checkable
class JobContext(Protocol):
    """What the platform gives a running job. Methods raise LeaseLost once the run is lost."""

    checkpoint_dir: Path  # resume from here if a checkpoint exists; write atomically

    def heartbeat(self) -> None:
        """Renew the lease now; raises LeaseLost if the run was taken away."""

    def report_progress(
        self, env_step: int, total_env_steps: int, steps_per_second: float
    ) -> None:
        """Record progress (shown by `tasrp status`); also renews the lease."""

    def write_curves(self, rows: list[tuple[int, str, float]]) -> None:
        """Upsert training-curve points (env_step, metric, value)."""

    def write_evaluations(self, rows: list[EvaluationRow]) -> None:
        """Upsert evaluation rounds, keyed by (scenario, round)."""

    def write_artifact(self, kind: str, path: Path) -> None:
        """Record a file the run produced, with its sha256; keyed by (kind, path)."""

    def should_stop(self) -> bool:
        """True once the worker must stop (signal, lost lease): checkpoint, raise JobStopped."""


def file_sha256(path: Path) -> str:
    """The hex sha256 of an artifact file, as recorded with it and checked on reading it back."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()
