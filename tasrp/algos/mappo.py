"""MAPPO: one Gaussian actor shared by both agents, a centralised reward critic (SPEC §4).

Loss per minibatch: L = L_ppo^r - L_ent (Eqs. 33, 36 without cost or teacher terms).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tasrp.algos.base import Algorithm, Batch, LearnerState, PolicyOutput
from tasrp.algos.critics import Critics, make_optimizer
from tasrp.algos.losses import entropy_bonus
from tasrp.algos.networks import actor_input, actor_input_size, gaussian_actor
from tasrp.algos.ppo import ppo_update, schedule_metric_names, surrogate_terms
from tasrp.config import RunConfig
from tasrp.env.model import NUM_UAVS

Array = jax.Array
ACTION_SIZE = 4

MAPPO_METRICS = (
    "actor_loss",
    "entropy",
    "kl",
    "clip_fraction",
    "value_loss",
    "actor_grad_norm",
    "critic_grad_norm",
)


def build_mappo(config: RunConfig) -> Algorithm:
    """MAPPO with the shared hyper-parameters of config.train."""
    train = config.train
    actor = gaussian_actor(train, ACTION_SIZE)
    critics = Critics(
        tuple(train.hidden_sizes), uses_cost=False, compute_dtype=train.compute_dtype
    )
    actor_tx, critic_tx = make_optimizer(train), make_optimizer(train)

    def init(key: Array, obs_size: int, critic_input_size: int) -> LearnerState:
        actor_key, critic_key = jax.random.split(key)
        width = actor_input_size(obs_size, train, NUM_UAVS)
        actor_params = actor.init(actor_key, jnp.zeros((1, width), jnp.float32))
        critic_params = critics.init(critic_key, critic_input_size)
        return LearnerState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_tx.init(actor_params),
            critic_opt_state=critic_tx.init(critic_params),
            lagrange=jnp.zeros((), jnp.float32),
        )

    def policy(actor_params, obs_norm: Array, obs_raw: Array) -> PolicyOutput:
        del obs_raw  # the monolithic actor sees only the normalised observation
        mean, log_std = actor.apply(actor_params, actor_input(obs_norm, train.actor_agent_id))
        return PolicyOutput(mean, jnp.broadcast_to(log_std, mean.shape), {})

    def actor_loss(actor_params, minibatch: Batch, lagrange: Array):
        del lagrange
        terms = surrogate_terms(
            policy(actor_params, minibatch.obs_norm, minibatch.obs), minibatch, train.clip_eps
        )
        loss = terms.reward_loss - entropy_bonus(terms.entropy, train.entropy_coef)
        metrics = {
            "actor_loss": loss,
            "entropy": terms.entropy,
            "kl": terms.kl,
            "clip_fraction": terms.clip_fraction,
        }
        return loss, metrics

    def update(learner: LearnerState, batch: Batch, key: Array):
        return ppo_update(
            learner,
            batch,
            key,
            train=train,
            critics=critics,
            actor_loss=actor_loss,
            actor_tx=actor_tx,
            critic_tx=critic_tx,
        )

    return Algorithm(
        name="mappo",
        uses_cost=False,
        init=init,
        policy=policy,
        values=critics.values,
        update=update,
        metric_names=MAPPO_METRICS + schedule_metric_names(train),
    )
