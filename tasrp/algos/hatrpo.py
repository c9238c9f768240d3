"""HATRPO (Kuba et al., heterogeneous-agent trust region learning; HARL's behaviour; SPEC §4).

HAPPO's sequential scheme (`heterogeneous.py`) with one trust-region step per agent on the whole
batch (HARL uses a single actor minibatch for HATRPO): maximise the surrogate
E[M * rho * A] subject to mean KL(pi_old || pi_new) <= delta = 0.01, by conjugate gradient on
the Fisher-vector product (10 iterations, damping 0.1), the step scaled to the quadratic KL
bound and a backtracking line search (10 fractions 0.8^i) that keeps the first fraction with
KL <= delta and a positive surrogate improvement, else no step (`trust_region.trpo_update`).
No entropy term and no actor optimiser state.

`agent_objectives` and `trust_region_metrics` are shared with MACPO (`macpo.py`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from tasrp.algos import distributions
from tasrp.algos.base import Algorithm, Batch
from tasrp.algos.heterogeneous import AgentBatch, AgentStep, StackedActors, build_heterogeneous
from tasrp.algos.sequential import weighted_ratio_surrogate
from tasrp.algos.trust_region import policy_mean_kl_fn, trpo_update
from tasrp.config import RunConfig, TrustRegionConfig
from tasrp.env.model import NUM_UAVS

Array = jax.Array

HATRPO_AGENT_METRICS = (
    "actor_loss",
    "improvement",
    "expected_improve",
    "entropy",
    "kl",
    "accepted",
    "step_fraction",
)


class AgentObjectives(NamedTuple):
    """Functions of one agent's parameters on its batch (scalars).

    reward: E[M rho A_r] (to maximise); cost: E[M rho A_c]; kl: mean KL(pi_old || pi) from the
    agent's parameters before its step (zero, with zero gradient, there).
    """

    reward: Callable[[Any], Array]
    cost: Callable[[Any], Array]
    kl: Callable[[Any], Array]


def agent_objectives(actors: StackedActors, old_params: Any, agent: AgentBatch) -> AgentObjectives:
    """The surrogates and KL of one agent, whose parameters before the step are `old_params`."""

    def surrogate(advantage: Array) -> Callable[[Any], Array]:
        def objective(params: Any) -> Array:
            log_prob = actors.log_prob(params, agent)
            return weighted_ratio_surrogate(log_prob, agent.log_prob, advantage, agent.factor)

        return objective

    return AgentObjectives(
        reward=surrogate(agent.reward_advantage),
        cost=surrogate(agent.cost_advantage),
        kl=policy_mean_kl_fn(actors.distribution, old_params, agent.obs_norm),
    )


def trust_region_metrics(
    actors: StackedActors,
    objectives: AgentObjectives,
    old_params: Any,
    new_params: Any,
    agent: AgentBatch,
) -> dict[str, Array]:
    """actor_loss (-surrogate after the step), improvement (surrogate gain), entropy and KL of
    the new policy on the agent's batch."""
    reward_new = objectives.reward(new_params)
    _, log_std = actors.distribution(new_params, agent.obs_norm)
    return {
        "actor_loss": -reward_new,
        "improvement": reward_new - objectives.reward(old_params),
        "entropy": jnp.mean(distributions.entropy(log_std)),
        "kl": objectives.kl(new_params),
    }


def hatrpo_agent_step(
    actors: StackedActors,
    config: TrustRegionConfig,
    agent_params: Any,
    opt_state: Any,
    agent: AgentBatch,
    key: Array,
) -> tuple[Any, Any, dict[str, Array]]:
    """One TRPO step of one agent on its whole batch `[N, ...]` (module docstring)."""
    del key  # deterministic given the batch
    objectives = agent_objectives(actors, agent_params, agent)
    new_params, info = trpo_update(objectives.reward, objectives.kl, agent_params, config)
    metrics = {
        **trust_region_metrics(actors, objectives, agent_params, new_params, agent),
        "expected_improve": info.expected_improve,
        "accepted": info.accepted.astype(jnp.float32),
        "step_fraction": info.step_fraction,
    }
    return new_params, opt_state, metrics


def build_hatrpo(config: RunConfig, num_agents: int = NUM_UAVS) -> Algorithm:
    """HATRPO with config.trust_region's step parameters and config.train's critics."""

    def make_agent_step(actors: StackedActors, batch: Batch) -> AgentStep:
        del batch

        def step(params: Any, opt_state: Any, agent: AgentBatch, key: Array):
            return hatrpo_agent_step(actors, config.trust_region, params, opt_state, agent, key)

        return step

    return build_heterogeneous(
        config,
        uses_cost=False,
        make_agent_step=make_agent_step,
        agent_metric_names=HATRPO_AGENT_METRICS,
        actor_tx=None,
        num_agents=num_agents,
    )
