"""Shared PPO machinery: minibatch epochs over a `Batch`, the clipped surrogates of one policy.

`ppo_update` runs K epochs x M minibatches (Table 5: 4 x 8), each step one Adam step of the
actor on an algorithm's loss and one of the critics on Eq. 35; algorithms with one actor shared
by both agents (MAPPO, TASRP and its ablations) use it as is. Algorithms with sequential
per-agent updates reuse `flatten_batch`, `shuffled_minibatches`, `surrogate_terms` and
`critic_step` in their own loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from tasrp.algos import distributions, losses
from tasrp.algos.base import Batch, LearnerState, PolicyOutput
from tasrp.algos.critics import Critics
from tasrp.algos.networks import project_log_std
from tasrp.config import TrainConfig

Array = jax.Array
# skrl's KLAdaptiveLR defaults (kl_factor, lr_factor, min_lr, max_lr).
KL_FACTOR, LR_FACTOR, MIN_LEARNING_RATE, MAX_LEARNING_RATE = 2.0, 1.5, 1e-6, 1e-2
ActorLossFn = Callable[[Any, Batch, Array], tuple[Array, dict[str, Array]]]


def flatten_batch(batch: Batch) -> Batch:
    """[T, B, ...] -> [T * B, ...]: every sample keeps both agents on its agent axis."""
    return jax.tree_util.tree_map(lambda x: x.reshape((-1, *x.shape[2:])), batch)


def shuffled_minibatches(batch: Batch, key: Array, num_minibatches: int) -> Batch:
    """Random permutation of a flat `[N, ...]` batch split into `[M, N / M, ...]`."""
    size = batch.obs.shape[0]
    order = jax.random.permutation(key, size)
    return jax.tree_util.tree_map(
        lambda x: x[order].reshape((num_minibatches, size // num_minibatches, *x.shape[1:])),
        batch,
    )


def first_minibatch(batch: Batch, key: Array, num_minibatches: int) -> Batch:
    """Minibatch 0 of `ppo_update`'s first epoch on `batch` `[T, B, ...]` with shuffle key
    `key`: `[T * B / M, ...]`, advantages normalised (benchmarks and diagnostics)."""
    minibatches = shuffled_minibatches(
        normalize_advantages(flatten_batch(batch)), key, num_minibatches
    )
    return jax.tree_util.tree_map(lambda x: x[0], minibatches)


def normalize_advantages(batch: Batch) -> Batch:
    """Reward advantages standardised over the batch; cost advantages only centred."""
    return batch._replace(
        reward_advantage=losses.standardize(batch.reward_advantage),
        cost_advantage=losses.center(batch.cost_advantage),
    )


class SurrogateTerms(NamedTuple):
    """Per-minibatch policy terms (scalars): Eq. 33 loss, Eq. 34 loss, entropy, KL, clip share."""

    reward_loss: Array
    cost_loss: Array
    entropy: Array
    kl: Array
    clip_fraction: Array


def surrogate_terms(output: PolicyOutput, minibatch: Batch, clip_eps: float) -> SurrogateTerms:
    """Ratios of the current policy `output` against the behaviour policy stored in the batch.

    kl is the exact mean KL(pi_old || pi) of the diagonal Gaussians.
    """
    new_log_prob = distributions.log_prob(output.mean, output.log_std, minibatch.action)
    log_ratio = new_log_prob - minibatch.log_prob
    return SurrogateTerms(
        reward_loss=losses.clipped_surrogate_loss(log_ratio, minibatch.reward_advantage, clip_eps),
        cost_loss=losses.clipped_cost_surrogate(log_ratio, minibatch.cost_advantage, clip_eps),
        entropy=jnp.mean(distributions.entropy(output.log_std)),
        kl=jnp.mean(
            distributions.kl_divergence(
                minibatch.mean, minibatch.log_std, output.mean, output.log_std
            )
        ),
        clip_fraction=losses.clip_fraction(log_ratio, clip_eps),
    )


def global_norm(tree: Any) -> Array:
    """sqrt of the sum of squares of every leaf (gradient-norm diagnostics)."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def critic_step(
    critic_params: dict[str, Any],
    critic_opt_state: Any,
    minibatch: Batch,
    critics: Critics,
    critic_tx: optax.GradientTransformation,
    value_coef: float,
) -> tuple[dict[str, Any], Any, dict[str, Array]]:
    """One Adam step of every critic on Eq. 35; returns (params, opt state, metrics)."""
    targets = {"reward": minibatch.reward_target, "cost": minibatch.cost_target}
    (_, errors), grads = jax.value_and_grad(critics.loss, has_aux=True)(
        critic_params, minibatch.critic_input, targets, value_coef
    )
    updates, critic_opt_state = critic_tx.update(grads, critic_opt_state, critic_params)
    metrics = {"value_loss": errors["reward"], "critic_grad_norm": global_norm(grads)}
    if critics.uses_cost:
        metrics["cost_value_loss"] = errors["cost"]
    return optax.apply_updates(critic_params, updates), critic_opt_state, metrics


def schedule_metric_names(train: TrainConfig) -> tuple[str, ...]:
    """The metric `ppo_update` adds under train.lr_schedule: the mean actor learning rate of
    the update's steps with kl_adaptive, none with the fixed rate."""
    return ("learning_rate",) if train.lr_schedule == "kl_adaptive" else ()


def adapt_learning_rate(opt_state: Any, kl: Array, kl_threshold: float) -> Any:
    """One step of skrl's KLAdaptiveLR on an `inject_hyperparams` optimiser state: the rate
    divided by LR_FACTOR when the epoch's mean KL `kl` exceeds KL_FACTOR * kl_threshold,
    multiplied by it below kl_threshold / KL_FACTOR, kept in [MIN, MAX_LEARNING_RATE]."""
    rate = opt_state.hyperparams["learning_rate"]
    rate = jnp.where(kl > KL_FACTOR * kl_threshold, rate / LR_FACTOR, rate)
    rate = jnp.where(kl < kl_threshold / KL_FACTOR, rate * LR_FACTOR, rate)
    rate = jnp.clip(rate, MIN_LEARNING_RATE, MAX_LEARNING_RATE)
    return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": rate})


def ppo_update(
    learner: LearnerState,
    batch: Batch,
    key: Array,
    *,
    train: TrainConfig,
    critics: Critics,
    actor_loss: ActorLossFn,
    actor_tx: optax.GradientTransformation,
    critic_tx: optax.GradientTransformation,
) -> tuple[LearnerState, dict[str, Array]]:
    """K epochs of M shuffled minibatches on `batch` `[T, B, A, ...]`.

    `actor_loss(actor_params, minibatch, lagrange) -> (loss, metrics)` is minimised by one
    Adam step per minibatch (the log-std projected back into its bounds,
    `networks.project_log_std`), then the critics take theirs. Advantages are normalised over the
    whole batch first. Returned metrics are means over every minibatch step (the KL included).
    With train.lr_schedule kl_adaptive both learning rates follow the actor's mean KL after
    each epoch (`adapt_learning_rate`), as skrl's PPO steps its KLAdaptiveLR.
    """
    adaptive = train.lr_schedule == "kl_adaptive"
    flat = normalize_advantages(flatten_batch(batch))

    def minibatch_step(state: LearnerState, minibatch: Batch):
        (_, actor_metrics), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor_params, minibatch, state.lagrange
        )
        updates, actor_opt_state = actor_tx.update(grads, state.actor_opt_state, state.actor_params)
        actor_params = project_log_std(
            optax.apply_updates(state.actor_params, updates), train.min_log_std, train.max_log_std
        )
        critic_params, critic_opt_state, critic_metrics = critic_step(
            state.critic_params,
            state.critic_opt_state,
            minibatch,
            critics,
            critic_tx,
            train.value_coef,
        )
        metrics = {
            **actor_metrics,
            **critic_metrics,
            "actor_grad_norm": global_norm(grads),
        }
        if adaptive:
            metrics["learning_rate"] = state.actor_opt_state.hyperparams["learning_rate"]
        new_state = state.replace(
            actor_params=actor_params,
            actor_opt_state=actor_opt_state,
            critic_params=critic_params,
            critic_opt_state=critic_opt_state,
        )
        return new_state, metrics

    def epoch(state: LearnerState, epoch_key: Array):
        minibatches = shuffled_minibatches(flat, epoch_key, train.num_minibatches)
        state, metrics = jax.lax.scan(minibatch_step, state, minibatches)
        if adaptive:
            kl, threshold = jnp.mean(metrics["kl"]), train.kl_threshold
            state = state.replace(
                actor_opt_state=adapt_learning_rate(state.actor_opt_state, kl, threshold),
                critic_opt_state=adapt_learning_rate(state.critic_opt_state, kl, threshold),
            )
        return state, metrics

    learner, metrics = jax.lax.scan(epoch, learner, jax.random.split(key, train.update_epochs))
    return learner, jax.tree_util.tree_map(jnp.mean, metrics)
