"""A batch of pursuit envs whose auto-reset samples only the layouts it needs.

Drawing a layout (rejection sampling of starts, rule and random obstacles) costs several
physics steps. `PursuitEnv.step` draws one for every env on every step because under
`vmap` both sides of a per-env condition are computed. Here the step is vmapped without
the reset, then up to `reset_slots` done envs are compacted (`jnp.nonzero` with a fixed
size) and only those draw fresh episodes; if more envs finish in one step, every env
draws (a rare, still exact fallback). The fresh episode of env b comes from env b's own
key exactly as in `PursuitEnv.step`, so both paths give identical trajectories.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State
from jax import Array

from tasrp.env.pursuit import PursuitEnv, apply_reset


class BatchedPursuitEnv:
    """`num_envs` copies of `env`: reset(key) -> State [B], step(State [B], action [B, 2, 4])."""

    def __init__(self, env: PursuitEnv, num_envs: int, reset_slots: int | None = None):
        self.env = env
        self.num_envs = num_envs
        self.reset_slots = reset_slots or max(4, min(num_envs, num_envs // 32))

    def reset(self, key: Array) -> State:
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))

    def step(self, state: State, action: Array) -> State:
        stepped, reset_keys = jax.vmap(self.env.transition)(state, action)
        done = stepped.done > 0

        def compact(stepped: State) -> State:
            (idx,) = jnp.nonzero(done, size=self.reset_slots, fill_value=self.num_envs)
            payload = jax.vmap(self.env.reset_payload)(
                reset_keys[jnp.minimum(idx, self.num_envs - 1)]
            )
            valid = idx < self.num_envs
            # Scatter the fresh episodes to their envs; the fill index points past the end
            # and is dropped.
            full = jax.tree.map(
                lambda leaf, new: (
                    jnp.zeros_like(new, shape=(self.num_envs,) + new.shape[1:])
                    .at[jnp.where(valid, idx, self.num_envs)]
                    .set(new, mode="drop")
                ),
                payload,
                payload,
            )
            return apply_reset(stepped, full, done)

        def everyone(stepped: State) -> State:
            payload = jax.vmap(self.env.reset_payload)(reset_keys)
            return apply_reset(stepped, payload, done)

        return jax.lax.cond(done.sum() > self.reset_slots, everyone, compact, stepped)
