"""`--batch`: how many runs of one batch key a worker trains as one vmapped program.

`auto` (docs/platform.md "Run batches"): on the CPU 1 (a batch there only shares out the
same cores); on a GPU, as many as the device's free memory holds at `run_memory_estimate`
bytes a run (`batch_capacity`), at most `MAX_AUTO_BATCH`, and at least 1. The claim
(`claim_batch`) then takes no more than the queued runs of the lead's batch key, so a batch
is the smallest of the three. Larger batches train more transitions per second in total on
a large card at the paper's 1,024 envs (docs/BENCHMARKS.md
train_throughput_tasrp_3seeds_h100), so the rule takes the largest that fits.

A number N > 1 is checked against the same capacity before anything is claimed
(`check_batch_fits`): a batch the device's free memory (the host's available memory on the
CPU) would not hold is refused with `BatchTooLargeError`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from tasrp.config import RunConfig, batch_config

# The paper's largest batch: TASRP and its five ablations x 3 seeds, and noisy TASRP x 3.
MAX_AUTO_BATCH = 21
# A run's device memory as a multiple of its TrainState's bytes: the compiled chunk's bytes
# per member on an H100 for a TASRP batch of one, the largest per member of the batches of
# 1-21 measured (docs/BENCHMARKS.md batch_throughput_gpu, batch_memory_estimate_cpu), so a
# larger batch is overestimated (by up to half), never under.
PEAK_PER_STATE_BYTES = 48.7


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


class BatchTooLargeError(ValueError):
    """`--batch N` asks for more runs than the device's free memory holds (one line)."""


def available_host_bytes() -> int | None:
    """The host's available memory (Linux `MemAvailable`), or None where unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def free_device_bytes(device: Any) -> int | None:
    """Free bytes of `device`'s memory: from `memory_stats()` (limit minus in use) on an
    accelerator, the host's available memory on the CPU; None where neither is reported."""
    if device.platform == "cpu":
        return available_host_bytes()
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if not stats or "bytes_limit" not in stats:
        return None
    return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))


def _default_device(device: Any) -> Any:
    if device is None:
        import jax

        return jax.devices()[0]
    return device


def _capacity(config: RunConfig, free: int) -> int:
    """How many runs of `config`'s batch `free` bytes hold at `run_memory_estimate` a run."""
    return int(free // max(1, run_memory_estimate(config)))


def batch_capacity(config: RunConfig, device: Any = None) -> int | None:
    """How many runs of `config`'s batch `device` (default: jax's first device) holds in its
    free memory at `run_memory_estimate` bytes a run; None where its memory is not reported."""
    free = free_device_bytes(_default_device(device))
    return None if free is None else _capacity(config, free)


def auto_batch_size(config: RunConfig, device: Any = None) -> int:
    """The `--batch auto` size for a batch led by `config` on `device` (default: jax's
    first device)."""
    device = _default_device(device)
    if device.platform == "cpu":
        return 1
    fits = batch_capacity(config, device)
    if fits is None:
        return 1
    return int(max(1, min(MAX_AUTO_BATCH, fits)))


def check_batch_fits(config: RunConfig, size: int, device: Any = None) -> None:
    """Raise BatchTooLargeError when `size` runs of `config`'s batch would not fit the free
    memory of `device` (default: jax's first device); a batch of one, or a device that
    reports no memory, always passes."""
    if size <= 1:
        return
    device = _default_device(device)
    free = free_device_bytes(device)  # read once: the message names the figure it judged
    if free is None:
        return
    fits = _capacity(config, free)
    if size <= fits:
        return
    need = size * run_memory_estimate(config)
    where = "the host's available" if device.platform == "cpu" else "the device's free"
    raise BatchTooLargeError(
        f"--batch {size}: {size} {config.algorithm} runs need about {need / 2**30:.1f} GiB, "
        f"{where} memory is {free / 2**30:.1f} GiB (holds {fits}); ask for fewer or --batch auto"
    )
