"""TASRP (sections 4.2-4.5): safety-residual actor with risk-adaptive fusion, blocking-obstacle
teacher, reward and cost critics, Lagrangian objective, blocking-improvement reward.

The ablations of Table 10 are the flags of `TasrpConfig` (SPEC §4). They reach the program as
`TasrpSwitches`, 0/1 values that may be traced, so `tasrp` and its five ablations are one
program (docs/training.md "Run batches"): the network always has every head, the cost critic
always exists, and a switched-off term is selected away (`jnp.where`) and contributes nothing:

* use_residual  0: the action mean is the tracking head's mu_trk (no residual, gate or
  teacher); the safety and gate heads exist but get no gradient;
* use_explicit_risk  0: alpha = alpha_max * gate (Eq. 24 with r = 1);
* use_teacher  0: no L_aux (Eq. 29);
* use_cost  0: no lambda_c term, no cost-critic loss (its parameters never move), lambda_c
  stays 0.

Every variant keeps the blocking-improvement reward of Eq. 38. Eq. 37's cost is EpCost, the
mean team cost of the episodes that finished in the iteration's rollout (`lagrange.py`); the
cost critic's R^c only shapes the cost advantages of Eq. 34.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from tasrp.algos import observation_geometry as obs_geo
from tasrp.algos.base import Algorithm, Batch, LearnerState, PolicyFn, PolicyOutput
from tasrp.algos.critics import Critics, make_optimizer
from tasrp.algos.lagrange import finished_episode_cost, lagrange_update
from tasrp.algos.losses import entropy_bonus
from tasrp.algos.networks import (
    MLP,
    POLICY_GAIN,
    DenseParams,
    LogStd,
    actor_input,
    actor_input_size,
)
from tasrp.algos.ppo import ppo_update, schedule_metric_names, surrogate_terms
from tasrp.config import RunConfig, TasrpConfig, TrainConfig
from tasrp.env import geometry
from tasrp.env.model import NUM_UAVS
from tasrp.env.params import EnvParams

Array = jax.Array
ACTION_SIZE = 4
RESIDUAL_SIZE = 2  # roll, pitch


class TasrpHeads(NamedTuple):
    """Actor outputs for `[..., O]` observations.

    tracking [..., 4] mu_trk; residual [..., 2] delta_raw = tanh(f_safe) * delta_max (Eq. 19);
    gate [...] alpha_bar = sigmoid(f_alpha) (section 4.3); log_std [4] (clamped to
    [min_log_std, max_log_std], `networks.LogStd`).
    """

    tracking: Array
    residual: Array
    gate: Array
    log_std: Array


HEADS = (("tracking", ACTION_SIZE), ("safety", RESIDUAL_SIZE), ("gate", 1))


class TasrpActor(nn.Module):
    """Shared encoder phi with tracking, safety-residual and gate heads (section 4.2); every
    variant has all of them (use_residual selects whether the mean uses them). The encoder
    is computed in compute_dtype, the heads in float32 (`networks.MLP`).

    The three heads are three dense layers (their own parameters, `networks.DenseParams`)
    applied as one `[hidden, 4 + 2 + 1]` matmul: one pass over the encoder's
    features forward and backward instead of three.
    """

    hidden_sizes: Sequence[int]
    init_log_std: float
    residual_max: float
    min_log_std: float
    max_log_std: float
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs: Array) -> TasrpHeads:
        features = MLP(self.hidden_sizes, self.compute_dtype, name="encoder")(obs)
        width = features.shape[-1]
        heads = [DenseParams(size, POLICY_GAIN, name=name)(width) for name, size in HEADS]
        kernel = jnp.concatenate([kernel for kernel, _ in heads], axis=1)
        bias = jnp.concatenate([bias for _, bias in heads])
        outputs = features @ kernel + bias
        ends = np.cumsum([size for _, size in HEADS])
        tracking, safety, gate_logit = jnp.split(outputs, ends[:-1], axis=-1)
        log_std = LogStd(
            ACTION_SIZE, self.init_log_std, self.min_log_std, self.max_log_std, name="log_std"
        )()
        residual = jnp.tanh(safety) * self.residual_max
        return TasrpHeads(tracking, residual, nn.sigmoid(gate_logit[..., 0]), log_std)


def fused_mean(
    tracking: Array, residual: Array, gate: Array, risk: Array, alpha_max: float
) -> tuple[Array, Array]:
    """mu = mu_trk + M(alpha * delta_raw), alpha = alpha_max * gate * r (Eqs. 22, 24, 25).

    tracking [..., 4], residual [..., 2], gate [...], risk [...]. Returns (mu [..., 4], alpha).
    """
    alpha = geometry.fusion_weight(gate, risk, alpha_max)
    return tracking + geometry.embed_roll_pitch(alpha[..., None] * residual), alpha


def auxiliary_loss(residual: Array, teacher: Array, weight: float) -> Array:
    """L_aux = lambda_aux E[|delta_raw - delta_tea|^2] (Eq. 29); residual, teacher [..., 2]."""
    return weight * jnp.mean(jnp.sum(jnp.square(residual - teacher), axis=-1))


class TasrpSwitches(NamedTuple):
    """The ablation switches of one run (SPEC §4) as 0/1 values: Python floats or traced
    float32 scalars (a batch's members; `[M]` under the batch vmap)."""

    use_teacher: Any
    use_explicit_risk: Any
    use_residual: Any
    use_cost: Any


def tasrp_switches(cfg: TasrpConfig) -> TasrpSwitches:
    """cfg's flags as float32 0/1 scalars (the traced form a batch stacks)."""
    return TasrpSwitches(
        *(jnp.asarray(float(getattr(cfg, name)), jnp.float32) for name in TasrpSwitches._fields)
    )


def _on(switch: Any) -> Any:
    """A switch as the condition of `jnp.where`."""
    return jnp.asarray(switch) > 0


def tasrp_metric_names(cfg: TasrpConfig) -> tuple[str, ...]:
    """The metric keys a run with these flags reports (the update computes those of every
    flag set: `tasrp_metric_names(TasrpConfig())`)."""
    names = ["actor_loss", "reward_surrogate", "entropy", "kl", "clip_fraction", "value_loss"]
    if cfg.use_cost:
        names += ["cost_surrogate", "cost_value_loss", "mean_cost_return"]
    if cfg.use_teacher:
        names += ["aux_loss", "teacher_norm"]
    if cfg.use_residual:
        names += ["mean_gate", "mean_alpha", "residual_norm"]
        if cfg.use_explicit_risk:
            names += ["mean_risk"]
    return (*names, "actor_grad_norm", "critic_grad_norm")


def tasrp_policy(
    actor: TasrpActor,
    cfg: TasrpConfig,
    env: EnvParams,
    switches: TasrpSwitches,
    with_agent_id: bool,
    actor_params: Any,
    obs_norm: Array,
    obs_raw: Array,
) -> PolicyOutput:
    """The fused Gaussian of Eqs. 18-25 for `[..., A, O]` observations.

    Risk (Eq. 23) comes from the raw observation; without explicit risk r = 1; without the
    residual branch the mean is mu_trk; with `with_agent_id` the encoder also reads the
    agent's one-hot id (`networks.actor_input`). extras: residual [..., A, 2], gate, risk,
    alpha [..., A] (computed for every variant).
    """
    heads = actor.apply(actor_params, actor_input(obs_norm, with_agent_id))
    log_std = jnp.broadcast_to(heads.log_std, heads.tracking.shape)
    risk = jnp.where(
        _on(switches.use_explicit_risk),
        obs_geo.explicit_risk(obs_raw, env, cfg),
        jnp.ones_like(heads.gate),
    )
    fused, alpha = fused_mean(heads.tracking, heads.residual, heads.gate, risk, cfg.alpha_max)
    mean = jnp.where(_on(switches.use_residual), fused, heads.tracking)
    extras = {"residual": heads.residual, "gate": heads.gate, "risk": risk, "alpha": alpha}
    return PolicyOutput(mean, log_std, extras)


def tasrp_actor_loss(
    policy: PolicyFn,
    cfg: TasrpConfig,
    switches: TasrpSwitches,
    train: TrainConfig,
    env: EnvParams,
    actor_params: Any,
    minibatch: Batch,
    lagrange: Array,
) -> tuple[Array, dict[str, Array]]:
    """L = L_ppo^r + lambda_c L_ppo^c + L_aux - L_ent (Eq. 36) on a minibatch `[N, A, ...]`.

    The cost term counts with use_cost, L_aux with use_teacher (the teacher of Eqs. 26-28 is
    computed from the raw observations); returns (loss, metrics), the metrics of every flag
    set (a run reports those of `tasrp_metric_names`).
    """
    output = policy(actor_params, minibatch.obs_norm, minibatch.obs)
    terms = surrogate_terms(output, minibatch, train.clip_eps)
    teacher = obs_geo.teacher_residual(minibatch.obs, env, cfg)
    aux = auxiliary_loss(output.extras["residual"], teacher, cfg.aux_weight)
    loss = (
        terms.reward_loss
        - entropy_bonus(terms.entropy, train.entropy_coef)
        + jnp.where(_on(switches.use_cost), lagrange * terms.cost_loss, 0.0)
        + jnp.where(_on(switches.use_teacher), aux, 0.0)
    )
    metrics = {
        "actor_loss": loss,
        "reward_surrogate": terms.reward_loss,
        "entropy": terms.entropy,
        "kl": terms.kl,
        "clip_fraction": terms.clip_fraction,
        "cost_surrogate": terms.cost_loss,
        "aux_loss": aux,
        "teacher_norm": jnp.mean(jnp.linalg.norm(teacher, axis=-1)),
        "mean_gate": jnp.mean(output.extras["gate"]),
        "mean_alpha": jnp.mean(output.extras["alpha"]),
        "residual_norm": jnp.mean(jnp.linalg.norm(output.extras["residual"], axis=-1)),
        "mean_risk": jnp.mean(output.extras["risk"]),
    }
    return loss, metrics


def build_tasrp(config: RunConfig, switches: TasrpSwitches | None = None) -> Algorithm:
    """TASRP or one of its ablations: the one program of the family, its switches `switches`
    (traced, a batch member's) or, by default, config.tasrp's flags."""
    train, cfg, env = config.train, config.tasrp, config.env
    if switches is None:
        switches = tasrp_switches(cfg)
    actor = TasrpActor(
        tuple(train.hidden_sizes),
        train.init_log_std,
        cfg.residual_max,
        train.min_log_std,
        train.max_log_std,
        train.compute_dtype,
    )
    critics = Critics(
        tuple(train.hidden_sizes),
        uses_cost=True,
        cost_loss_on=switches.use_cost,
        compute_dtype=train.compute_dtype,
    )
    actor_tx, critic_tx = make_optimizer(train), make_optimizer(train)
    policy = partial(tasrp_policy, actor, cfg, env, switches, train.actor_agent_id)
    actor_loss = partial(tasrp_actor_loss, policy, cfg, switches, train, env)
    cost_on = _on(switches.use_cost)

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
            lagrange=jnp.where(cost_on, jnp.float32(cfg.lagrange_init), jnp.float32(0.0)),
        )

    def update(learner: LearnerState, batch: Batch, key: Array):
        learner, metrics = ppo_update(
            learner,
            batch,
            key,
            train=train,
            critics=critics,
            actor_loss=actor_loss,
            actor_tx=actor_tx,
            critic_tx=critic_tx,
        )
        episode_cost, episodes = finished_episode_cost(batch)
        lagrange = lagrange_update(
            learner.lagrange,
            episode_cost,
            episodes,
            cfg.cost_budget,
            cfg.lagrange_lr,
            cfg.lagrange_max,
        )
        learner = learner.replace(lagrange=jnp.where(cost_on, lagrange, learner.lagrange))
        return learner, {**metrics, "mean_cost_return": jnp.mean(batch.cost_return)}

    def reward_bonus(obs: Array, next_obs: Array) -> Array:
        return obs_geo.blocking_reward(obs, next_obs, env, cfg)

    return Algorithm(
        name=config.algorithm,
        uses_cost=True,
        init=init,
        policy=policy,
        values=critics.values,
        update=update,
        metric_names=tasrp_metric_names(TasrpConfig()) + schedule_metric_names(train),
        reported_metric_names=tasrp_metric_names(cfg) + schedule_metric_names(train),
        reward_bonus=reward_bonus,
    )
