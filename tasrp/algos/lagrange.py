"""Lagrange multiplier of the cost constraint (Eq. 37)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def lagrange_update(
    multiplier: Array, mean_cost: Array, budget: float, learning_rate: float, max_value: float
) -> Array:
    """lambda_c <- Proj_[0, lambda_max](lambda_c + beta (c_bar - C)) (Eq. 37); scalars.

    `mean_cost` is the batch mean of the discounted cost-to-go estimates R^c (SPEC §4).
    """
    return jnp.clip(multiplier + learning_rate * (mean_cost - budget), 0.0, max_value)
