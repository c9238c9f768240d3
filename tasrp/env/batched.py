"""A batch of pursuit envs whose auto-reset samples only the layouts it needs.

Drawing a layout (rejection sampling of starts, rule and random obstacles) costs several
physics steps. `PursuitEnv.step` draws one for every env on every step because under
`vmap` both sides of a per-env condition are computed. Here the step is vmapped without
the reset, then the done envs are compacted (`jnp.nonzero` with a fixed size) in rounds of
`reset_slots` and only those draw fresh episodes. All rounds are one `while` loop: the
first always runs, further ones only on the rare steps where more envs finish, so a step
costs ceil(done / reset_slots) rounds rather than a draw for every env, also when the step
is vmapped over seeds, where a `lax.cond` would compute both branches. Keeping the first
round inside the loop compiles the reset once, not twice (less XLA compile time:
docs/BENCHMARKS.md "Measurements cited by code comments"). The fresh episode of env b
comes from env b's own key exactly as in `PursuitEnv.step`, so both give identical
trajectories.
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

    def reset(self, key: Array, noise_std: Array | None = None) -> State:
        """`num_envs` fresh episodes; `noise_std` [4] as in `PursuitEnv.reset`."""
        keys = jax.random.split(key, self.num_envs)
        return jax.vmap(lambda k: self.env.reset(k, noise_std=noise_std))(keys)

    def step(self, state: State, action: Array, max_rounds: int | None = None) -> State:
        """One step of every env; `max_rounds` caps the reset rounds (the benchmark's
        `step_one_round` times the step with 1), leaving later done envs un-reset."""
        stepped, reset_keys = jax.vmap(self.env.transition)(state, action)
        done = stepped.done > 0
        slots = self.reset_slots
        # Round r resets the done envs whose rank among the done ones is in [r S, (r+1) S).
        rank = jnp.cumsum(done) - 1
        rounds = (done.sum() + slots - 1) // slots
        if max_rounds is not None:
            rounds = jnp.minimum(rounds, max_rounds)

        def reset_round(r: Array, current: State) -> State:
            return self.reset_compacted(current, reset_keys, done & (rank // slots == r))

        return jax.lax.fori_loop(0, jnp.maximum(rounds, 1), reset_round, stepped)

    def reset_compacted(self, stepped: State, reset_keys: Array, mask: Array) -> State:
        """Fresh episodes for the envs in `mask`, of which there must be <= `reset_slots`.

        One round of `step`'s reset; a method of its own so that bench/env_throughput.py
        can time it alone.
        """
        (idx,) = jnp.nonzero(mask, size=self.reset_slots, fill_value=self.num_envs)
        source = jnp.minimum(idx, self.num_envs - 1)
        payload = jax.vmap(self.env.reset_payload)(
            reset_keys[source], stepped.info["noise_std"][source]
        )
        valid = idx < self.num_envs
        # Scatter the fresh episodes to their envs; the fill index points past the end and
        # is dropped.
        full = jax.tree.map(
            lambda new: (
                jnp.zeros_like(new, shape=(self.num_envs,) + new.shape[1:])
                .at[jnp.where(valid, idx, self.num_envs)]
                .set(new, mode="drop")
            ),
            payload,
        )
        return apply_reset(stepped, full, mask)
