"""Centralised critics shared by every algorithm: a reward critic and, optionally, a cost critic.

Each is a `ValueCritic` MLP on the normalised global state plus the agent's one-hot id; both
predict in normalised value units (the value statistics of the shared layer map them back).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax

from tasrp.algos.losses import value_loss
from tasrp.algos.networks import ValueCritic
from tasrp.config import TrainConfig

Array = jax.Array
CRITIC_NAMES = ("reward", "cost")


@dataclass(frozen=True)
class Critics:
    """The critic set of one algorithm: "reward", plus "cost" when uses_cost.

    cost_loss_on: a 0/1 switch (may be traced) on the cost critic's term of Eq. 35; off, the
    cost critic gets no gradient and never moves (TASRP's use_cost 0 in a run batch).
    compute_dtype: the torsos' matmul and activation dtype (`networks.MLP`).
    """

    hidden_sizes: Sequence[int]
    uses_cost: bool
    cost_loss_on: Any = 1.0
    compute_dtype: str = "float32"

    @property
    def names(self) -> tuple[str, ...]:
        return CRITIC_NAMES if self.uses_cost else CRITIC_NAMES[:1]

    @property
    def module(self) -> ValueCritic:
        return ValueCritic(tuple(self.hidden_sizes), self.compute_dtype)

    def init(self, key: Array, input_size: int) -> dict[str, Any]:
        """Independent parameters per critic; each critic's key depends on its name only, so
        the reward critic is the same with or without a cost critic."""
        sample = jnp.zeros((1, input_size), jnp.float32)
        return {
            name: self.module.init(jax.random.fold_in(key, CRITIC_NAMES.index(name)), sample)
            for name in self.names
        }

    def values(self, params: dict[str, Any], inputs: Array) -> dict[str, Array]:
        """inputs `[..., A, C]` -> {name: `[..., A]`} in normalised value units."""
        return {name: self.module.apply(params[name], inputs) for name in self.names}

    def loss(
        self, params: dict[str, Any], critic_input: Array, targets: dict[str, Array], coef: float
    ) -> tuple[Array, dict[str, Array]]:
        """Eq. 35: eta * sum over critics of E[(V(s) - R_hat)^2], targets normalised.

        critic_input `[N, A, C]`, targets {name: `[N, A]`}. Returns (loss, per-critic MSE).
        """
        predictions = self.values(params, critic_input)
        errors = {name: value_loss(predictions[name], targets[name]) for name in self.names}
        counted = dict(errors)
        if self.uses_cost:
            counted["cost"] = jnp.where(jnp.asarray(self.cost_loss_on) > 0, errors["cost"], 0.0)
        return coef * sum(counted.values()), errors


def clipped_adam(learning_rate: Any, max_grad_norm: float) -> optax.GradientTransformation:
    """Adam (eps 1e-5) after global-norm gradient clipping."""
    return optax.chain(
        optax.clip_by_global_norm(max_grad_norm), optax.adam(learning_rate, eps=1e-5)
    )


def make_optimizer(train: TrainConfig) -> optax.GradientTransformation:
    """`clipped_adam` at Table 5's rate; with train.lr_schedule kl_adaptive the rate is a
    hyper-parameter in the optimiser state (`opt_state.hyperparams["learning_rate"]`, which
    `ppo.adapt_learning_rate` moves)."""
    if train.lr_schedule == "kl_adaptive":
        scheduled = optax.inject_hyperparams(clipped_adam, static_args=("max_grad_norm",))
        return scheduled(learning_rate=train.learning_rate, max_grad_norm=train.max_grad_norm)
    return clipped_adam(train.learning_rate, train.max_grad_norm)
