"""The contract between the shared training layer and an algorithm.

The shared layer (rollout, GAE, normalisation, critics: `tasrp.algos.rollout`,
`tasrp.algos.critics`) owns the environment and the statistics; an algorithm is an
`Algorithm` record of pure functions over its own parameters:

* `init(key, obs_size, critic_input_size) -> LearnerState`
* `policy(actor_params, obs_norm [..., A, O], obs_raw [..., A, O]) -> PolicyOutput`, the
  Gaussian of each agent given its own observation (per-agent actors stack their parameters
  on a leading agent axis and vmap inside `policy`);
* `update(learner, batch, key) -> (learner, metrics)`, one iteration's learning step on a
  `Batch` shaped `[T, B, A, ...]`; `metrics` has exactly the keys of `metric_names`;
* `reward_bonus(obs, next_obs) -> [..., A]`, an algorithm-specific reward added to the
  environment's (TASRP's Eq. 38), or None.

Per-agent data stay explicit everywhere: A = 2 agents on the axis after the batch axes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
from flax import struct

Array = jax.Array


class PolicyOutput(NamedTuple):
    """An agent's Gaussian policy on `[..., A, O]` observations.

    mean `[..., A, act]`, log_std `[..., A, act]` (broadcast from the state-independent
    parameter), extras: algorithm diagnostics such as TASRP's risk, each `[..., A, ...]`.
    """

    mean: Array
    log_std: Array
    extras: dict[str, Array]


@struct.dataclass
class LearnerState:
    """Everything an algorithm learns: parameters, optimiser states, the Lagrange multiplier.

    critic_params maps "reward" (and "cost" when the algorithm has a cost critic) to flax
    parameters; lagrange is a scalar: TASRP's lambda_c (Eq. 37), MACPO's record of CPO's cost
    dual (not an input of its update), 0 and never updated without a cost critic.
    """

    actor_params: Any
    critic_params: dict[str, Any]
    actor_opt_state: Any
    critic_opt_state: Any
    lagrange: Array


class Batch(NamedTuple):
    """One iteration's training data, `[T, B, ...]` (or flattened `[N, ...]` in minibatches).

    obs            [.., A, O]      raw observation the action was taken from
    obs_norm       [.., A, O]      the same, normalised with this iteration's statistics
    critic_input   [.., A, G + A]  normalised global state + the agent's one-hot id
    action         [.., A, act]    sampled (unclipped) action
    log_prob       [.., A]         its log-probability under the behaviour policy
    mean, log_std  [.., A, act]    the behaviour policy (for exact KL)
    reward_advantage [.., A]       GAE of the (shaped) reward, raw scale
    reward_target  [.., A]         lambda-return, normalised by the value statistics
    reward_return  [.., A]         lambda-return, raw scale
    cost_advantage, cost_target, cost_return [.., A]  the same for the cost (zeros when the
                                   algorithm has no cost critic)
    episode_done   [..]            1 where an episode ended at this step (failure or time limit)
    episode_cost   [..]            that episode's team cost (undiscounted sum of the per-step
                                   cost, mean over agents), 0 where none ended: the EpCost of
                                   the Lagrange update and of MACPO's constraint
    """

    obs: Array
    obs_norm: Array
    critic_input: Array
    action: Array
    log_prob: Array
    mean: Array
    log_std: Array
    reward_advantage: Array
    reward_target: Array
    reward_return: Array
    cost_advantage: Array
    cost_target: Array
    cost_return: Array
    episode_done: Array
    episode_cost: Array


PolicyFn = Callable[[Any, Array, Array], PolicyOutput]
InitFn = Callable[[Array, int, int], LearnerState]
UpdateFn = Callable[[LearnerState, Batch, Array], tuple[LearnerState, dict[str, Array]]]
ValuesFn = Callable[[dict[str, Any], Array], dict[str, Array]]
RewardBonusFn = Callable[[Array, Array], Array]


@dataclass(frozen=True)
class Algorithm:
    """An algorithm as a record of pure functions (see the module docstring).

    values(critic_params, critic_input [..., A, C]) -> {"reward": [..., A], "cost": ...}
    gives the critics' outputs in normalised value units; uses_cost says whether a cost
    critic exists (and cost advantages / targets are computed). metric_names are the keys
    `update` returns; reported_metric_names, those the run reports (default: all of them; a
    TASRP ablation computes the family's metrics and reports its own).
    """

    name: str
    uses_cost: bool
    init: InitFn
    policy: PolicyFn
    values: ValuesFn
    update: UpdateFn
    metric_names: tuple[str, ...]
    reward_bonus: RewardBonusFn | None = None
    reported_metric_names: tuple[str, ...] | None = None

    @property
    def reported_metrics(self) -> tuple[str, ...]:
        """The metric keys the run reports (curves, chunk metrics)."""
        if self.reported_metric_names is None:
            return self.metric_names
        return self.reported_metric_names
