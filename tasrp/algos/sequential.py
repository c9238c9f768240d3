"""HAPPO / HATRPO's sequential update scheme (HARL behaviour; SPEC §4).

Each update draws a fresh random order of the agents and updates them one after another. Agent
i_k's surrogate weights every sample by

    M = prod_{j updated before i_k} pi_j^new(a_j | o_j) / pi_j^old(a_j | o_j),

the product of the probability ratios of the agents already updated (held constant:
stop_gradient). As in HARL's runner, an agent's ratio is measured right after its own update,
from its log-probabilities of the batch actions just before and just after that update, and is
multiplied into the factor handed to the next agent. Log-probabilities here are joint over the
action dimensions (the sum of per-dimension log-densities), so exp(new - old) equals HARL's
product of per-dimension ratios.

Agents' parameters live in one pytree with a leading agent axis `[N, ...]` (every agent has the
same architecture), so the loop over agents is a `lax.scan` with dynamic agent indices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax
import jax.numpy as jnp

Array = jax.Array
Carry = TypeVar("Carry")
Info = TypeVar("Info")


def agent_order(key: Array, num_agents: int) -> Array:
    """A uniformly random permutation of range(num_agents), `[N]` int32; use a fresh key per
    update."""
    return jax.random.permutation(key, num_agents).astype(jnp.int32)


def happo_weighting(log_ratios: Array, updated: Array) -> Array:
    """M per sample: the product of exp(log_ratio) over the agents already updated.

    `log_ratios` `[N, ...]`: per agent, log pi_new(a|o) - log pi_old(a|o) on the batch (entries
    of agents not yet updated are ignored); `updated` `[N]` bool. Returns `[...]`, under
    stop_gradient; all ones when no agent has been updated.
    """
    mask = jnp.reshape(updated, updated.shape + (1,) * (log_ratios.ndim - 1))
    ratios = jnp.where(mask, jnp.exp(log_ratios), 1.0)
    return jax.lax.stop_gradient(jnp.prod(ratios, axis=0))


def update_factor(factor: Array, log_prob_new: Array, log_prob_old: Array) -> Array:
    """Multiply the just-updated agent's ratio into the running factor (all `[...]`,
    stop_gradient)."""
    return jax.lax.stop_gradient(factor * jnp.exp(log_prob_new - log_prob_old))


def sequential_update(
    order: Array,
    agent_update_fn: Callable[[Carry, Array, Array], tuple[Carry, Info]],
    log_prob_fn: Callable[[Carry, Array], Array],
    carry: Carry,
) -> tuple[Carry, Array, Info]:
    """Update the agents one by one in `order` (`[N]` int), maintaining HAPPO's factor M.

    `agent_update_fn(carry, agent_id, factor) -> (carry, info)` updates agent `agent_id` (a
    traced int32 scalar) given M `[...]` for the batch; `log_prob_fn(carry, agent_id) -> [...]` is
    that agent's joint log-probability of the batch actions under the parameters held in
    `carry`. The first agent sees M = 1. Runs under `lax.scan`. Returns (final carry, the factor
    after all agents `[...]`, infos stacked along a leading axis in visiting order).
    """
    first_agent = order[0]
    factor_shape = jax.eval_shape(log_prob_fn, carry, first_agent)
    factor = jnp.ones(factor_shape.shape, factor_shape.dtype)

    def visit(state: tuple[Carry, Array], agent_id: Array) -> tuple[tuple[Carry, Array], Info]:
        carry_k, factor_k = state
        log_prob_old = log_prob_fn(carry_k, agent_id)
        carry_next, info = agent_update_fn(carry_k, agent_id, factor_k)
        log_prob_new = log_prob_fn(carry_next, agent_id)
        return (carry_next, update_factor(factor_k, log_prob_new, log_prob_old)), info

    (carry, factor), infos = jax.lax.scan(visit, (carry, factor), order.astype(jnp.int32))
    return carry, factor, infos


def tree_take(stacked: Any, index: Array) -> Any:
    """Agent `index`'s slice of a pytree whose leaves are `[N, ...]`."""
    return jax.tree_util.tree_map(lambda leaf: leaf[index], stacked)


def tree_put(stacked: Any, index: Array, value: Any) -> Any:
    """`stacked` with agent `index`'s slice replaced by `value` (leaves `[N, ...]` / `[...]`)."""
    return jax.tree_util.tree_map(lambda leaf, new: leaf.at[index].set(new), stacked, value)


def weighted_ratio_surrogate(
    log_prob_new: Array, log_prob_old: Array, advantage: Array, factor: Array
) -> Array:
    """HATRPO / MACPO surrogate to maximise: mean over samples of M * ratio * A.

    All inputs `[...]` (one agent's batch); `factor` is M from `sequential_update`.
    """
    return jnp.mean(factor * jnp.exp(log_prob_new - log_prob_old) * advantage)


def happo_clipped_surrogate(
    log_prob_new: Array, log_prob_old: Array, advantage: Array, factor: Array, clip_eps: float
) -> Array:
    """HAPPO surrogate to maximise: mean of M * min(ratio A, clip(ratio, 1 -+ eps) A).

    All inputs `[...]`; M multiplies the clipped minimum, as in HARL.
    """
    ratio = jnp.exp(log_prob_new - log_prob_old)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return jnp.mean(factor * jnp.minimum(ratio * advantage, clipped * advantage))
