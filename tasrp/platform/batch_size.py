"""`--batch auto`: how many runs of one batch key a worker trains as one vmapped program.

The rule (docs/platform.md "Run batches"): on the CPU 1 (a batch there only shares out the
same cores); on a GPU, as many as the device's free memory holds at `run_memory_estimate`
bytes a run, at most `MAX_AUTO_BATCH`, and at least 1. The claim (`claim_batch`) then takes
no more than the queued runs of the lead's batch key, so a batch is the smallest of the
three. Larger batches train more transitions per second in total on a large card at the
paper's 1,024 envs (docs/BENCHMARKS.md train_throughput_tasrp_3seeds_h100), so the rule
takes the largest that fits.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from tasrp.config import RunConfig, batch_config

# The paper's largest batch: TASRP and its five ablations x 3 seeds, and noisy TASRP x 3.
MAX_AUTO_BATCH = 21
# A run's device memory as a multiple of its TrainState's bytes: XLA's memory analysis of
# one chunk on the CPU (docs/BENCHMARKS.md batch_memory_estimate_cpu), to be replaced by the
# GPU's measured peak per member.
PEAK_PER_STATE_BYTES = 18.4


def state_bytes(config: RunConfig) -> int:
    """Bytes of one run's TrainState (computed from shapes, nothing run)."""
    import jax

    from tasrp.training.job import batch_trainer

    leaves = jax.tree_util.tree_leaves(batch_trainer(config).state_template())
    return sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in leaves)


def run_memory_estimate(config: RunConfig) -> int:
    """Estimated device bytes one more member of `config`'s batch needs (computed once per
    batch key)."""
    return _batch_memory_estimate(batch_config(config))


@functools.lru_cache(maxsize=16)
def _batch_memory_estimate(batch: RunConfig) -> int:
    return int(state_bytes(batch) * PEAK_PER_STATE_BYTES)


def free_device_bytes(device: Any) -> int | None:
    """Free bytes of `device`'s memory from `memory_stats()` (limit minus in use), or None
    where the platform reports none."""
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if not stats or "bytes_limit" not in stats:
        return None
    return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))


def auto_batch_size(config: RunConfig, device: Any = None) -> int:
    """The `--batch auto` size for a batch led by `config` on `device` (default: jax's
    first device)."""
    if device is None:
        import jax

        device = jax.devices()[0]
    if device.platform == "cpu":
        return 1
    free = free_device_bytes(device)
    if free is None:
        return 1
    fits = free // max(1, run_memory_estimate(config))
    return int(max(1, min(MAX_AUTO_BATCH, fits)))
