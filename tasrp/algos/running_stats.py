"""Running mean / variance (Chan et al.'s parallel merge) for observation and value normalisation.

One `RunningStats` pytree per normalised quantity: the actors' observations `[O]`, the critics'
global state `[G]`, and the reward / cost value targets `[]`. Before any update the statistics are
mean 0, variance 1, so normalisation starts as the identity.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

Array = jax.Array

# Variance floor: keeps a feature that has been constant so far from blowing up when it moves.
_VARIANCE_EPS = 1e-6
# Normalised observations are clipped to this many standard deviations.
OBS_CLIP = 10.0


@struct.dataclass
class RunningStats:
    """Count, mean and sum of squared deviations (M2) of every sample seen so far.

    count [] (float32), mean [*shape], m2 [*shape].
    """

    count: Array
    mean: Array
    m2: Array


def init_stats(shape: tuple[int, ...] = ()) -> RunningStats:
    """Empty statistics for samples of `shape` (mean 0, variance 1 until the first update)."""
    return RunningStats(
        count=jnp.zeros((), jnp.float32),
        mean=jnp.zeros(shape, jnp.float32),
        m2=jnp.zeros(shape, jnp.float32),
    )


def update_stats(stats: RunningStats, samples: Array) -> RunningStats:
    """Merge a batch `[..., *shape]` (any number of leading dims) into the statistics."""
    feature_ndim = stats.mean.ndim
    flat = jnp.reshape(samples, (-1, *samples.shape[samples.ndim - feature_ndim :]))
    flat = flat.astype(jnp.float32)
    batch_count = jnp.asarray(flat.shape[0], jnp.float32)
    batch_mean = jnp.mean(flat, axis=0)
    batch_m2 = jnp.sum(jnp.square(flat - batch_mean), axis=0)
    total = stats.count + batch_count
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * (batch_count / total)
    m2 = stats.m2 + batch_m2 + jnp.square(delta) * (stats.count * batch_count / total)
    return RunningStats(count=total, mean=mean, m2=m2)


def variance(stats: RunningStats) -> Array:
    """Population variance `[*shape]`; 1 before any sample."""
    return jnp.where(stats.count > 0, stats.m2 / jnp.maximum(stats.count, 1.0), 1.0)


def std(stats: RunningStats) -> Array:
    """Standard deviation with the variance floor, `[*shape]`."""
    return jnp.sqrt(variance(stats) + _VARIANCE_EPS)


def normalize(stats: RunningStats, x: Array, clip: float | None = OBS_CLIP) -> Array:
    """(x - mean) / std, clipped to [-clip, clip] unless clip is None; x `[..., *shape]`."""
    z = (x - stats.mean) / std(stats)
    return z if clip is None else jnp.clip(z, -clip, clip)


def denormalize(stats: RunningStats, z: Array) -> Array:
    """Inverse of `normalize` without clipping: z * std + mean; z `[..., *shape]`."""
    return z * std(stats) + stats.mean
