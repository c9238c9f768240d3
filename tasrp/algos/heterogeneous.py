"""Shared core of the heterogeneous-agent algorithms `happo`, `hatrpo` and `macpo` (SPEC §4).

Every agent has its own Gaussian actor (no parameter sharing). The actors have one architecture,
so their parameters (and per-agent optimiser states) are stacked on a leading agent axis `[A, ...]`
and `policy` vmaps the actor over it. One update (HARL's on-policy HA runner):

1. every agent gets the team advantage, the mean over the agents of their GAE advantages
   (reward, and cost for MACPO; `team_advantages`), as HARL's HA runner gives every agent the
   one advantage of the shared reward; then it is normalised over the whole batch
   (`ppo.normalize_advantages`, as for MAPPO): `actor_batch`;
2. a fresh random agent order (`sequential.agent_order`); the agents are updated one after another
   by the algorithm's `AgentStep`, agent i_k seeing the factor M = prod of the probability
   ratios of the agents updated before it (`sequential.sequential_update`);
3. then the centralised critics (reward, and cost for MACPO) take K epochs x M minibatches of
   Adam steps on Eq. 35 (`ppo.critic_step`), as HARL trains its critic after the actors.

Rollout, GAE, normalisation, networks and critics are the shared layer's (`rollout.py`,
`networks.py`, `critics.py`); only steps 2-3 live here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from tasrp.algos import distributions
from tasrp.algos.base import Algorithm, Batch, LearnerState, PolicyOutput
from tasrp.algos.critics import Critics, make_optimizer
from tasrp.algos.networks import GaussianActor, gaussian_actor, project_log_std
from tasrp.algos.ppo import (
    critic_step,
    flatten_batch,
    normalize_advantages,
    shuffled_minibatches,
)
from tasrp.algos.sequential import agent_order, sequential_update, tree_put, tree_take
from tasrp.config import RunConfig, TrainConfig
from tasrp.env.model import NUM_UAVS

Array = jax.Array
ACTION_SIZE = 4


class AgentBatch(NamedTuple):
    """One agent's slice of a flat batch, `[N, ...]` (N = T * B samples).

    obs, obs_norm [N, O]; action [N, act]; log_prob [N] (behaviour policy); mean, log_std
    [N, act] (behaviour policy); reward_advantage, cost_advantage [N] (the team's, already
    normalised over the batch: `actor_batch`); factor [N]: HAPPO's M for this agent
    (stop_gradient).
    """

    obs: Array
    obs_norm: Array
    action: Array
    log_prob: Array
    mean: Array
    log_std: Array
    reward_advantage: Array
    cost_advantage: Array
    factor: Array


def team_advantages(batch: Batch) -> Batch:
    """Every agent's reward and cost advantages replaced by their mean over the agents.

    Advantages `[..., A]` -> the same shape, equal along A. GAE is linear in the rewards and
    values and the episode ends are per environment, so this is GAE of the team reward (the
    agents' mean reward) with the team value (their mean V(s, id)): HARL's one advantage of
    the shared reward and V(s) (docs/training.md, "Exploration and the team advantage").
    """

    def team(advantage: Array) -> Array:
        return jnp.broadcast_to(jnp.mean(advantage, axis=-1, keepdims=True), advantage.shape)

    return batch._replace(
        reward_advantage=team(batch.reward_advantage),
        cost_advantage=team(batch.cost_advantage),
    )


def actor_batch(batch: Batch) -> Batch:
    """The flat batch `[N, A, ...]` the agents' steps read: team advantages, normalised."""
    return normalize_advantages(team_advantages(flatten_batch(batch)))


def agent_view(flat: Batch, agent_id: Array, factor: Array) -> AgentBatch:
    """Agent `agent_id`'s (a traced int) samples of a flat batch `[N, A, ...]`, with M `[N]`."""

    def take(x: Array) -> Array:
        return jnp.take(x, agent_id, axis=1)

    return AgentBatch(
        obs=take(flat.obs),
        obs_norm=take(flat.obs_norm),
        action=take(flat.action),
        log_prob=take(flat.log_prob),
        mean=take(flat.mean),
        log_std=take(flat.log_std),
        reward_advantage=take(flat.reward_advantage),
        cost_advantage=take(flat.cost_advantage),
        factor=factor,
    )


@dataclass(frozen=True)
class StackedActors:
    """`num_agents` independent `GaussianActor`s with parameters stacked on axis 0."""

    actor: GaussianActor
    num_agents: int

    def init(self, key: Array, obs_size: int) -> Any:
        """Independent initial parameters per agent (leaves `[A, ...]`).

        One `init` per agent, then stacked, rather than a vmapped init (which batches the
        orthogonal initialiser's QR decompositions): the vmapped one can hang the CPU
        backend (docs/BENCHMARKS.md "Measurements cited by code comments").
        """
        sample = jnp.zeros((1, obs_size), jnp.float32)
        keys = jax.random.split(key, self.num_agents)
        per_agent = [self.actor.init(keys[i], sample) for i in range(self.num_agents)]
        return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *per_agent)

    def distribution(self, agent_params: Any, obs_norm: Array) -> tuple[Array, Array]:
        """One agent's Gaussian: obs_norm `[N, O]` -> (mean `[N, act]`, log_std `[N, act]`)."""
        mean, log_std = self.actor.apply(agent_params, obs_norm)
        return mean, jnp.broadcast_to(log_std, mean.shape)

    def log_prob(self, agent_params: Any, agent: AgentBatch) -> Array:
        """Joint log-probability `[N]` of the agent's batch actions under `agent_params`."""
        mean, log_std = self.distribution(agent_params, agent.obs_norm)
        return distributions.log_prob(mean, log_std, agent.action)

    def project(self, params: Any) -> Any:
        """Parameters (one agent's or stacked) with the log-std clipped into the actor's
        bounds (`networks.project_log_std`): applied after every actor step."""
        return project_log_std(params, self.actor.min_log_std, self.actor.max_log_std)

    def policy(self, actor_params: Any, obs_norm: Array, obs_raw: Array) -> PolicyOutput:
        """Each agent's own actor on its own observation: `[..., A, O]` -> `[..., A, act]`."""
        del obs_raw  # the actors see only normalised observations
        per_agent = jnp.moveaxis(obs_norm, -2, 0)  # [A, ..., O]
        mean, log_std = jax.vmap(self.actor.apply)(actor_params, per_agent)
        mean = jnp.moveaxis(mean, 0, -2)  # [..., A, act]
        return PolicyOutput(mean, jnp.broadcast_to(log_std, mean.shape), {})


def stacked_actors(train: TrainConfig, num_agents: int = NUM_UAVS) -> StackedActors:
    """The per-agent actors of config.train's sizes (MLP torso, 4-D Gaussian head)."""
    return StackedActors(gaussian_actor(train, ACTION_SIZE), num_agents)


AgentStep = Callable[[Any, Any, AgentBatch, Array], tuple[Any, Any, dict[str, Array]]]
"""`(agent_params, agent_opt_state, agent_batch, key) -> (params, opt_state, metrics)`: one
agent's whole update in one iteration; metrics are scalars."""


class UpdateKeys(NamedTuple):
    """The keys one update draws from its key: agent order, agents' steps, critic epochs."""

    order: Array
    agents: Array
    critics: Array


def split_update_key(key: Array) -> UpdateKeys:
    return UpdateKeys(*jax.random.split(key, 3))


def agent_key(agents_key: Array, agent_id: Array) -> Array:
    """The key of agent `agent_id`'s step (independent of the visiting order)."""
    return jax.random.fold_in(agents_key, agent_id)


def sequential_actor_update(
    actors: StackedActors,
    agent_step: AgentStep,
    actor_params: Any,
    actor_opt_state: Any,
    flat: Batch,
    order: Array,
    agents_key: Array,
) -> tuple[Any, Any, dict[str, Array]]:
    """Update the agents one by one in `order` (`[A]`) on a flat batch `[N, A, ...]`.

    Agent k's step gets its slice of the batch with M = the product of exp(log pi_new -
    log pi_old) of the agents updated before it, each measured on the batch right after that
    agent's update (HARL). Returns (stacked params, stacked optimiser states, the agents'
    metrics `[A]` in visiting order).
    """

    def log_prob_fn(carry: tuple[Any, Any], agent_id: Array) -> Array:
        params = tree_take(carry[0], agent_id)
        return actors.log_prob(params, agent_view(flat, agent_id, jnp.ones(())))

    def update_agent(carry: tuple[Any, Any], agent_id: Array, factor: Array):
        params, opt_state = carry
        new_params, new_opt_state, metrics = agent_step(
            tree_take(params, agent_id),
            tree_take(opt_state, agent_id),
            agent_view(flat, agent_id, factor),
            agent_key(agents_key, agent_id),
        )
        params = tree_put(params, agent_id, actors.project(new_params))
        return (params, tree_put(opt_state, agent_id, new_opt_state)), metrics

    (actor_params, actor_opt_state), _, metrics = sequential_update(
        order, update_agent, log_prob_fn, (actor_params, actor_opt_state)
    )
    return actor_params, actor_opt_state, metrics


def critic_epochs(
    critic_params: dict[str, Any],
    critic_opt_state: Any,
    flat: Batch,
    key: Array,
    critics: Critics,
    critic_tx: optax.GradientTransformation,
    train: TrainConfig,
) -> tuple[dict[str, Any], Any, dict[str, Array]]:
    """K epochs x M shuffled minibatches of `ppo.critic_step` on a flat batch `[N, A, ...]`.

    Returns (params, optimiser state, metrics averaged over every step).
    """

    def epoch(state: tuple[dict[str, Any], Any], epoch_key: Array):
        def step(inner: tuple[dict[str, Any], Any], minibatch: Batch):
            params, opt_state, metrics = critic_step(
                inner[0], inner[1], minibatch, critics, critic_tx, train.value_coef
            )
            return (params, opt_state), metrics

        minibatches = shuffled_minibatches(flat, epoch_key, train.num_minibatches)
        return jax.lax.scan(step, state, minibatches)

    (critic_params, critic_opt_state), metrics = jax.lax.scan(
        epoch, (critic_params, critic_opt_state), jax.random.split(key, train.update_epochs)
    )
    return critic_params, critic_opt_state, jax.tree_util.tree_map(jnp.mean, metrics)


def heterogeneous_update(
    learner: LearnerState,
    batch: Batch,
    key: Array,
    *,
    actors: StackedActors,
    agent_step: AgentStep,
    critics: Critics,
    critic_tx: optax.GradientTransformation,
    train: TrainConfig,
) -> tuple[LearnerState, dict[str, Array]]:
    """One iteration's update on `batch` `[T, B, A, ...]` (module docstring, steps 1-3).

    Metrics: each agent-step metric averaged over the agents, and the critics' metrics.
    """
    keys = split_update_key(key)
    flat = actor_batch(batch)
    order = agent_order(keys.order, batch.action.shape[-2])
    actor_params, actor_opt_state, agent_metrics = sequential_actor_update(
        actors, agent_step, learner.actor_params, learner.actor_opt_state, flat, order, keys.agents
    )
    critic_params, critic_opt_state, critic_metrics = critic_epochs(
        learner.critic_params, learner.critic_opt_state, flat, keys.critics, critics, critic_tx,
        train,
    )
    learner = learner.replace(
        actor_params=actor_params,
        actor_opt_state=actor_opt_state,
        critic_params=critic_params,
        critic_opt_state=critic_opt_state,
    )
    metrics = {name: jnp.mean(value) for name, value in agent_metrics.items()}
    return learner, {**metrics, **critic_metrics}


def critic_metric_names(uses_cost: bool) -> tuple[str, ...]:
    """The keys of `critic_epochs`'s metrics."""
    if uses_cost:
        return ("value_loss", "cost_value_loss", "critic_grad_norm")
    return ("value_loss", "critic_grad_norm")


def build_heterogeneous(
    config: RunConfig,
    *,
    uses_cost: bool,
    make_agent_step: Callable[[StackedActors, Batch], AgentStep],
    agent_metric_names: tuple[str, ...],
    actor_tx: optax.GradientTransformation | None,
    num_agents: int = NUM_UAVS,
) -> Algorithm:
    """An `Algorithm` with one actor per agent, sequential agent updates and shared critics.

    `make_agent_step(actors, batch)` gives the algorithm's `AgentStep` for one iteration's batch
    `[T, B, A, ...]` (MACPO reads its constraint from the batch); `agent_metric_names` are the
    keys of that step's metrics. `actor_tx` is each agent's own optimiser (HAPPO's Adam), or
    None for steps that need no optimiser state (HATRPO, MACPO).
    """
    train = config.train
    actors = stacked_actors(train, num_agents)
    critics = Critics(
        tuple(train.hidden_sizes), uses_cost=uses_cost, compute_dtype=train.compute_dtype
    )
    critic_tx = make_optimizer(train)

    def init(key: Array, obs_size: int, critic_input_size: int) -> LearnerState:
        actor_key, critic_key = jax.random.split(key)
        actor_params = actors.init(actor_key, obs_size)
        critic_params = critics.init(critic_key, critic_input_size)
        # Per-agent optimiser states: vmapped, so every leaf (Adam's count too) has the agent axis.
        actor_opt_state = () if actor_tx is None else jax.vmap(actor_tx.init)(actor_params)
        return LearnerState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_tx.init(critic_params),
            lagrange=jnp.zeros((), jnp.float32),
        )

    def update(learner: LearnerState, batch: Batch, key: Array):
        return heterogeneous_update(
            learner,
            batch,
            key,
            actors=actors,
            agent_step=make_agent_step(actors, batch),
            critics=critics,
            critic_tx=critic_tx,
            train=train,
        )

    return Algorithm(
        name=config.algorithm,
        uses_cost=uses_cost,
        init=init,
        policy=actors.policy,
        values=critics.values,
        update=update,
        metric_names=(*agent_metric_names, *critic_metric_names(uses_cost)),
    )
