"""Diagonal Gaussian policy distribution with a state-independent log-std (Eq. 18).

Actions are sampled unsquashed; the environment clips them to [-1, 1]. Means are `[..., act]`;
log-stds `[..., act]` or `[act]` (broadcast against the mean).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array

_LOG_2PI = math.log(2.0 * math.pi)


def sample(key: Array, mean: Array, log_std: Array) -> Array:
    """a = mean + exp(log_std) * eps, eps ~ N(0, I); `[..., act]`."""
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    return mean + jnp.exp(log_std) * noise


def log_prob(mean: Array, log_std: Array, action: Array) -> Array:
    """log N(action; mean, diag(exp(2 log_std))), summed over the action axis: `[...]`."""
    z = (action - mean) * jnp.exp(-log_std)
    per_dim = -0.5 * jnp.square(z) - log_std - 0.5 * _LOG_2PI
    return jnp.sum(per_dim, axis=-1)


def entropy(log_std: Array) -> Array:
    """Differential entropy sum_k (log_std_k + (1 + log 2 pi) / 2): `[...]`."""
    return jnp.sum(log_std + 0.5 * (1.0 + _LOG_2PI), axis=-1)


def kl_divergence(mean_p: Array, log_std_p: Array, mean_q: Array, log_std_q: Array) -> Array:
    """KL(p || q) between diagonal Gaussians, summed over the action axis: `[...]`."""
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    mean_term = jnp.square((mean_p - mean_q) * jnp.exp(-log_std_q))
    per_dim = 0.5 * (var_ratio + mean_term - 1.0) - (log_std_p - log_std_q)
    return jnp.sum(per_dim, axis=-1)
