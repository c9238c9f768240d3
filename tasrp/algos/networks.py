"""Flax networks shared by every algorithm: MLP torso [256, 256] ELU, Gaussian actor, critic.

Initialisation follows common PPO practice: orthogonal weights with gain sqrt(2) in hidden
layers, 0.01 on policy outputs (the initial mean is near zero and heads start almost silent),
1.0 on value outputs; zero biases.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from tasrp.config import TrainConfig

Array = jax.Array

HIDDEN_GAIN = math.sqrt(2.0)
POLICY_GAIN = 0.01
VALUE_GAIN = 1.0


def actor_input(obs_norm: Array, with_agent_id: bool) -> Array:
    """A shared actor's input `[..., A, O]` -> `[..., A, O + A]` with each agent's one-hot id
    appended (`train.actor_agent_id`), else the normalised observation unchanged."""
    if not with_agent_id:
        return obs_norm
    agents = obs_norm.shape[-2]
    ids = jnp.broadcast_to(jnp.eye(agents, dtype=obs_norm.dtype), (*obs_norm.shape[:-1], agents))
    return jnp.concatenate([obs_norm, ids], axis=-1)


def actor_input_size(obs_size: int, train: TrainConfig, agents: int) -> int:
    """The width of `actor_input` for observations of `obs_size` values."""
    return obs_size + (agents if train.actor_agent_id else 0)


def dense_initializers(gain: float) -> tuple[Any, Any]:
    """The (kernel, bias) initialisers of every dense layer: orthogonal(gain), zeros."""
    return nn.initializers.orthogonal(gain), nn.initializers.zeros


def dense(features: int, gain: float, name: str | None = None, dtype: Any = None) -> nn.Dense:
    """Dense layer with orthogonal(gain) kernel and zero bias; float32 parameters, computed in
    `dtype` (None: the inputs' dtype)."""
    kernel_init, bias_init = dense_initializers(gain)
    return nn.Dense(features, kernel_init=kernel_init, bias_init=bias_init, name=name, dtype=dtype)


class DenseParams(nn.Module):
    """The kernel `[in, features]` and bias `[features]` of `dense(features, gain)`, under
    nn.Dense's parameter names and with its initialisers (the same values for the same key),
    returned instead of applied: heads that read the same features concatenate them into
    one matmul."""

    features: int
    gain: float

    @nn.compact
    def __call__(self, in_features: int) -> tuple[Array, Array]:
        kernel_init, bias_init = dense_initializers(self.gain)
        kernel = self.param("kernel", kernel_init, (in_features, self.features))
        return kernel, self.param("bias", bias_init, (self.features,))


class MLP(nn.Module):
    """Hidden layers with ELU activations: `[..., in] -> [..., hidden_sizes[-1]]` float32.

    compute_dtype (`train.compute_dtype`): the dtype of the hidden matmuls and activations.
    With bfloat16 the inputs and float32 kernels are cast down for each layer (the matmul
    accumulates in float32 on the GPU) and the features come back as float32, so every head
    and loss stays in float32; the gradients reach the parameters as float32.
    """

    hidden_sizes: Sequence[int]
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for width in self.hidden_sizes:
            x = nn.elu(dense(width, HIDDEN_GAIN, dtype=jnp.dtype(self.compute_dtype))(x))
        return x.astype(jnp.float32)


def bounded_log_std(raw: Array, min_log_std: float, max_log_std: float) -> Array:
    """The raw log-std parameter clamped to [min_log_std, max_log_std] (skrl's GaussianMixin
    `clip_log_std`); any shape.

    Written with `where` so the gradient is 1 on the closed interval (at a bound too: a
    parameter held there by `project_log_std` still learns back inwards) and 0 outside it.
    """
    return jnp.where(raw > max_log_std, max_log_std, jnp.where(raw < min_log_std, min_log_std, raw))


class LogStd(nn.Module):
    """State-independent learnable log-std `[action_size]` (Eq. 18), clamped to
    [min_log_std, max_log_std] in the forward pass (`bounded_log_std`)."""

    action_size: int
    init_log_std: float
    min_log_std: float
    max_log_std: float

    @nn.compact
    def __call__(self) -> Array:
        raw = self.param(
            "log_std", nn.initializers.constant(self.init_log_std), (self.action_size,)
        )
        return bounded_log_std(raw, self.min_log_std, self.max_log_std)


def _is_log_std(path: tuple[Any, ...]) -> bool:
    """Whether a parameter tree path ends at a `LogStd` parameter (a leaf named "log_std")."""
    return getattr(path[-1], "key", None) == "log_std"


def project_log_std(params: Any, min_log_std: float, max_log_std: float) -> Any:
    """`params` with every `LogStd` parameter (leaves named "log_std", any leading axes) clipped
    into [min_log_std, max_log_std]; other leaves unchanged.

    Applied after each optimiser step so the raw parameter never sits beyond a bound, where the
    forward clamp would give it zero gradient for good; the policy itself is unchanged (the
    forward pass clamps the same way).
    """

    def project(path: tuple[Any, ...], leaf: Array) -> Array:
        if _is_log_std(path):
            return jnp.clip(leaf, min_log_std, max_log_std)
        return leaf

    return jax.tree_util.tree_map_with_path(project, params)


def policy_std(params: Any, min_log_std: float, max_log_std: float) -> Array:
    """Mean of exp(clamped log-std) over every `LogStd` parameter of an actor's `params`: over
    the action dimensions, and over the agents for stacked per-agent actors (a scalar)."""
    stds = [
        jnp.exp(bounded_log_std(leaf, min_log_std, max_log_std)).ravel()
        for path, leaf in jax.tree_util.tree_leaves_with_path(params)
        if _is_log_std(path)
    ]
    return jnp.mean(jnp.concatenate(stds))


class GaussianActor(nn.Module):
    """Monolithic actor: `obs [..., O] -> (mean [..., act], log_std [act])`, the log-std
    clamped to [min_log_std, max_log_std]; the encoder computed in compute_dtype (`MLP`)."""

    hidden_sizes: Sequence[int]
    action_size: int
    init_log_std: float
    min_log_std: float
    max_log_std: float
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs: Array) -> tuple[Array, Array]:
        features = MLP(self.hidden_sizes, self.compute_dtype, name="encoder")(obs)
        mean = dense(self.action_size, POLICY_GAIN, name="mean")(features)
        log_std = LogStd(
            self.action_size, self.init_log_std, self.min_log_std, self.max_log_std, name="log_std"
        )()
        return mean, log_std


def gaussian_actor(train: TrainConfig, action_size: int) -> GaussianActor:
    """The Gaussian actor of config.train's sizes, initial log-std, log-std bounds and compute
    dtype."""
    return GaussianActor(
        tuple(train.hidden_sizes),
        action_size,
        train.init_log_std,
        train.min_log_std,
        train.max_log_std,
        train.compute_dtype,
    )


class ValueCritic(nn.Module):
    """Centralised critic: `[..., critic_input] -> [...]` (a scalar per input row); the torso
    computed in compute_dtype (`MLP`)."""

    hidden_sizes: Sequence[int]
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        features = MLP(self.hidden_sizes, self.compute_dtype, name="torso")(x)
        return dense(1, VALUE_GAIN, name="value")(features)[..., 0]


def critic_inputs(global_state: Array, num_agents: int) -> Array:
    """Global state plus each agent's one-hot id (CTDE critics, SPEC §4).

    global_state `[..., G]` (already normalised) -> `[..., A, G + A]`.
    """
    ids = jnp.eye(num_agents, dtype=global_state.dtype)
    tiled = jnp.broadcast_to(
        global_state[..., None, :], (*global_state.shape[:-1], num_agents, global_state.shape[-1])
    )
    ids = jnp.broadcast_to(ids, (*global_state.shape[:-1], num_agents, num_agents))
    return jnp.concatenate([tiled, ids], axis=-1)
