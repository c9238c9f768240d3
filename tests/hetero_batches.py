"""Planted batches and small configurations for the heterogeneous-agent algorithm tests
(HAPPO, HATRPO, MACPO): behaviour data drawn from the algorithm's own initial policy, so every
ratio starts at exactly 1, as after a real rollout."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp

from tasrp.algos.base import Batch
from tasrp.algos.distributions import log_prob, sample
from tasrp.config import make_run_config
from tasrp.env import layout_index as idx

STEPS, ENVS = 4, 6


def planted_config(name: str, **train):
    """Update-test sizes: [16, 16] networks, 6 envs x H = 4, 2 epochs x 2 minibatches."""
    sizes = {
        "hidden_sizes": [16, 16],
        "num_envs": ENVS,
        "rollout_length": STEPS,
        "num_minibatches": 2,
        "update_epochs": 2,
        "total_env_steps": ENVS * STEPS,
        **train,
    }
    return make_run_config(name, train=sizes)


def planted_batch(
    algorithm,
    actor_params,
    key,
    agents: int = 2,
    reward_scale: float = 1.0,
    cost_advantage_shift: float = 0.0,
    cost_return: float = 0.0,
) -> Batch:
    """A `[T, B, A, ...]` batch: random normalised observations, actions sampled from the
    policy at `actor_params` with their log-probs, random reward advantages times
    `reward_scale`, cost advantages correlated with the reward ones plus a shift, and a
    constant cost-to-go `cost_return`."""
    keys = jax.random.split(key, 5)
    shape = (STEPS, ENVS, agents)
    obs = jax.random.normal(keys[0], (*shape, idx.OBS_SIZE))
    out = algorithm.policy(actor_params, obs, obs)
    action = sample(keys[1], out.mean, out.log_std)
    reward_advantage = jax.random.normal(keys[2], shape) * reward_scale
    cost_advantage = 0.5 * jax.random.normal(keys[3], shape) - 0.5 * reward_advantage
    return Batch(
        obs=obs,
        obs_norm=obs,
        critic_input=jax.random.normal(keys[4], (*shape, idx.GLOBAL_STATE_SIZE + agents)),
        action=action,
        log_prob=log_prob(out.mean, out.log_std, action),
        mean=out.mean,
        log_std=out.log_std,
        reward_advantage=reward_advantage,
        reward_target=jax.random.normal(keys[4], shape),
        reward_return=jnp.zeros(shape),
        cost_advantage=cost_advantage + cost_advantage_shift,
        cost_target=jax.random.normal(keys[3], shape),
        cost_return=jnp.full(shape, cost_return),
    )
