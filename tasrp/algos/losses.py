"""Pure PPO-family losses (Eqs. 32-36): every function maps arrays to a scalar to minimise.

Inputs are per sample and per agent (`[..., A]` or flattened `[N]`); means run over every
element, so both agents weigh equally.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def clipped_surrogate_loss(log_ratio: Array, advantages: Array, clip_eps: float) -> Array:
    """Reward surrogate of Eq. 33 as a loss: -E[min(rho A, clip(rho, 1-eps, 1+eps) A)]."""
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))


def clipped_cost_surrogate(log_ratio: Array, cost_advantages: Array, clip_eps: float) -> Array:
    """Cost surrogate of Eq. 34 (pessimistic for a cost): E[max(rho A_c, clip(rho) A_c)]."""
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return jnp.mean(jnp.maximum(ratio * cost_advantages, clipped * cost_advantages))


def value_loss(predictions: Array, targets: Array) -> Array:
    """Mean squared error E[(V(s) - R)^2] of Eq. 35 (the eta weight is applied by the caller)."""
    return jnp.mean(jnp.square(predictions - targets))


def entropy_bonus(entropies: Array, coefficient: float) -> Array:
    """L_ent = beta_H E[H(pi(.|o))] of Eq. 36 (subtracted from the policy loss)."""
    return coefficient * jnp.mean(entropies)


def clip_fraction(log_ratio: Array, clip_eps: float) -> Array:
    """Share of samples whose ratio lies outside [1 - eps, 1 + eps] (a diagnostic)."""
    return jnp.mean((jnp.abs(jnp.exp(log_ratio) - 1.0) > clip_eps).astype(jnp.float32))


def standardize(x: Array, eps: float = 1e-8) -> Array:
    """(x - mean) / (std + eps) over every element (reward-advantage normalisation)."""
    return (x - jnp.mean(x)) / (jnp.std(x) + eps)


def center(x: Array) -> Array:
    """x - mean over every element (cost advantages keep their scale, so lambda_c means it)."""
    return x - jnp.mean(x)
