"""Generalised advantage estimation (Eqs. 30-31) with the two kinds of episode end.

A failure (obstacle crash, boundary crash, inter-UAV collision) ends the episode with no future
value: the bootstrap term is dropped. A time-limit truncation ends it too, but the future is
not zero: the bootstrap is V of the final (pre-reset) state. Both stop the advantage trace,
because the environment resets and the next transition belongs to a new episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def generalized_advantages(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: Array,
    episode_end: Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[Array, Array]:
    """GAE over a rollout, time-major.

    rewards, values, next_values `[T, ...]`: r_t, V(s_t) and V(s'_t), where s'_t is the state
    after step t (the pre-reset final state when the episode ended at t). terminated `[T, ...]`
    (broadcastable): 1 where step t was a failure (no bootstrap). episode_end `[T, ...]`
    (broadcastable): 1 where the episode ended at t for any reason (the trace stops).

        delta_t = r_t + gamma * (1 - terminated_t) * V(s'_t) - V(s_t)
        A_t     = delta_t + gamma * lambda * (1 - episode_end_t) * A_{t+1},   A_T = 0

    Returns (advantages, returns = advantages + values), both `[T, ...]`.
    """
    terminated = jnp.broadcast_to(terminated, rewards.shape).astype(rewards.dtype)
    episode_end = jnp.broadcast_to(episode_end, rewards.shape).astype(rewards.dtype)
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values
    decay = gamma * gae_lambda * (1.0 - episode_end)

    def backward(next_advantage: Array, step: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, step_decay = step
        advantage = delta + step_decay * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(rewards[0]), (deltas, decay), reverse=True
    )
    return advantages, advantages + values
