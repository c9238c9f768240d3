"""The training core: `make_train(config) -> train(key)` and the chunked `Trainer`.

Everything inside an iteration is pure JAX (rollout under `lax.scan`, GAE, minibatch epochs,
statistics, curve window); a chunk of N iterations is one jitted `lax.scan`, and the only host
work happens between chunks: metrics come back as arrays, the divergence check reads their
finite flags, and the caller may checkpoint, report or stop. A run batch (configs with equal
`tasrp.config.batch_key`: they differ only in the traced fields of `TracedSettings`, the seed
among them) runs as one vmapped program (`init_batch` / `run_chunk_batch`), results kept per
member; a single run is a batch of one.

    trainer = Trainer(config)
    state = trainer.init(seed_key(config.seed))
    state, metrics = trainer.run_chunk(state, 50)      # raises TrainingDivergedError on NaN/Inf
    kept, envs = checkpoint_parts(state)               # the state without envs; the envs
    state = trainer.resume(kept, envs)                  # exact; resume(kept, None) resets the envs
    mean_action = trainer.policy_apply(trainer.policy_params(state), obs)   # [..., 2, 4]

    batch = trainer.init_batch([config_a, config_b])    # equal batch_key; leaves gain [M]
    batch, metrics = trainer.run_chunk_batch(batch, 50)
    first = trainer.member_metrics(metrics, 0, config_a)   # config_a's own metric names

See docs/training.md for the design.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tasrp.algos import build_algorithm
from tasrp.algos.base import Algorithm, LearnerState
from tasrp.algos.networks import policy_std
from tasrp.algos.rollout import (
    Normalizers,
    build_batch,
    collect_rollout,
    init_normalizers,
    update_observation_stats,
)
from tasrp.algos.running_stats import RunningStats, normalize
from tasrp.algos.tasrp import TasrpSwitches, tasrp_switches
from tasrp.config import RunConfig, batch_config, batch_key
from tasrp.env.observation import observation_noise_std
from tasrp.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tasrp.training.training_curves import CurveWindow, advance_window, curve_rows, init_window

Array = jax.Array

__all__ = [
    "CheckpointError",
    "MemberPolicy",
    "PolicyParams",
    "TracedSettings",
    "TrainState",
    "Trainer",
    "TrainingDivergedError",
    "EnvCheckpoint",
    "checkpoint_parts",
    "curve_rows",
    "load_checkpoint",
    "load_policy",
    "load_policy_file",
    "make_member_policy_apply",
    "make_policy_apply",
    "make_train",
    "policy_template",
    "save_checkpoint",
    "save_policy",
    "seed_key",
    "traced_settings",
]


@struct.dataclass
class TracedSettings:
    """The values of a run's config that its compiled program takes as traced inputs (besides
    the seed, which picks the root key): runs that differ only in these share one program.

    noise_std [4]: the observation-noise stds, zeros when clean (`observation_noise_std`);
    switches: TASRP's ablation switches as 0/1 float32 scalars (`tasrp_switches`; read only
    by the TASRP family). Under a batch every leaf gains a leading member axis [M].
    """

    noise_std: Array
    switches: TasrpSwitches


def traced_settings(config: RunConfig) -> TracedSettings:
    """The TracedSettings of `config`."""
    return TracedSettings(observation_noise_std(config.env), tasrp_switches(config.tasrp))


@struct.dataclass
class TrainState:
    """The whole training state as one pytree (checkpointed in two parts: `checkpoint_parts`).

    learner: parameters, optimiser states, lambda_c; normalizers: running statistics;
    env_state: the batched Brax state of the B environments (mid-episode: with it a resumed
    run continues exactly); key: the loop's PRNG key; iteration: completed iterations
    (int32); window: the training-curve accumulators; settings: the run's traced config values.
    """

    settings: TracedSettings
    learner: LearnerState
    normalizers: Normalizers
    env_state: Any
    key: Array
    iteration: Array
    window: CurveWindow


class PolicyParams(NamedTuple):
    """What evaluation needs: the actor's parameters and the observation statistics."""

    actor_params: Any
    obs_stats: RunningStats


class MemberPolicy(NamedTuple):
    """A run batch member's evaluation policy: its PolicyParams and its TASRP switches
    (`TasrpSwitches` of float32 0/1 values; read only by the TASRP family)."""

    params: PolicyParams
    switches: TasrpSwitches


class TrainingDivergedError(RuntimeError):
    """A loss, parameter or statistic became NaN or Inf; nothing of that chunk is kept.

    seed_index: the index of the first diverging batch member (None for a single run)."""

    def __init__(
        self, iteration: int, env_step: int, quantities: list[str], seed_index: int | None
    ) -> None:
        self.iteration, self.env_step = iteration, env_step
        self.quantities, self.seed_index = quantities, seed_index
        where = "" if seed_index is None else f" (batch member {seed_index})"
        super().__init__(
            f"training diverged at iteration {iteration}, env step {env_step:,}{where}: "
            f"non-finite {', '.join(quantities)}"
        )


def seed_key(seed: int) -> Array:
    """The root PRNG key of a run (raw uint32[2], checkpoint friendly)."""
    return jax.random.PRNGKey(seed)


def make_env_for(config: RunConfig) -> Any:
    """The pursuit environment of config.env (imported lazily: MJX is heavy)."""
    from tasrp.env import PursuitEnv

    return PursuitEnv(config.env)


class EnvCheckpoint(NamedTuple):
    """A checkpoint's env part: the batched env state [B] with the physics the next step
    recomputes zeroed (`tasrp.env.pursuit.forget_recomputed_physics`), and the iteration it
    belongs to."""

    iteration: Array
    env_state: Any


def checkpoint_parts(state: TrainState) -> tuple[TrainState, EnvCheckpoint]:
    """`state` as a checkpoint keeps it, in two parts: the state without its env state
    (`env_state=None`: settings, learner, normalisers, loop key, iteration, curve window;
    what resumes the run) and its `EnvCheckpoint` (what makes the resume exact; most of the
    bytes). Works on member-stacked states and on shape templates."""
    from tasrp.env.pursuit import forget_recomputed_physics

    envs = EnvCheckpoint(state.iteration, forget_recomputed_physics(state.env_state))
    return state.replace(env_state=None), envs


# Folded into a resumed run's loop key to draw the envs a resume without its env part
# starts from, leaving the loop's own key stream as it was.
_RESUME_RESET_DATA = 0x7E5E7


def batch_env(env: Any, num_envs: int) -> Any:
    """`num_envs` copies of `env` whose auto-reset draws layouts only for done envs."""
    from tasrp.env.batched import BatchedPursuitEnv

    return BatchedPursuitEnv(env, num_envs)


def _strong_types(tree: Any) -> Any:
    """Drop weak types (e.g. a Python-float `done` from reset), so that the state after an
    iteration has exactly the initial avals and a chunk compiles once."""

    def strong(x: Any) -> Any:
        if getattr(x, "weak_type", False):
            return jnp.asarray(x, dtype=x.dtype)
        return x

    return jax.tree_util.tree_map(strong, tree)


def _init_keys(key: Array) -> tuple[Array, Array, Array]:
    """A run's root key -> (learner key, env key, loop key), the split `init` is made of."""
    learner_key, env_key, loop_key = jax.random.split(key, 3)
    return learner_key, env_key, loop_key


def _all_finite(tree: Any) -> Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


class TrainingProgram:
    """Pure functions of one run batch: init(key, settings) and run(state, n); no host effects.

    `config` is any member's config (the program depends on it only through
    `batch_config(config)`, plus the defaults of `init`); `env` is a single `PursuitEnv`
    (default: built from config.env), batched over config.train.num_envs with
    `BatchedPursuitEnv`.
    """

    def __init__(self, config: RunConfig, env: Any = None) -> None:
        self.config = config
        self.env = env if env is not None else make_env_for(config)
        self.batched_env = batch_env(self.env, config.train.num_envs)
        self.algorithm: Algorithm = build_algorithm(config)
        self.num_agents = self.env.num_agents
        train = config.train
        self.steps_per_iteration = train.steps_per_iteration
        if train.curve_every_env_steps + self.steps_per_iteration >= 2**31:
            raise ValueError("train.curve_every_env_steps too large for the int32 curve window")

    def algorithm_for(self, settings: TracedSettings) -> Algorithm:
        """The batch's algorithm with a member's (traced) TASRP switches."""
        return build_algorithm(self.config, settings.switches)

    def init(self, key: Array, settings: TracedSettings | None = None) -> TrainState:
        """The state before iteration 0 of the run whose root key is `key` and whose traced
        values are `settings` (default: those of the program's config)."""
        if settings is None:
            settings = traced_settings(self.config)
        return self.init_around(key, self.reset_envs(key, settings), settings)

    def reset_envs(self, key: Array, settings: TracedSettings) -> Any:
        """The batched env state [B] that `init(key, settings)` starts from. It depends on the
        env, B and the noise stds alone, so runs of different algorithms can share one
        compiled reset."""
        _, env_key, _ = _init_keys(key)
        return _strong_types(self.batched_env.reset(env_key, settings.noise_std))

    def init_around(self, key: Array, env_state: Any, settings: TracedSettings) -> TrainState:
        """`init(key, settings)` given its `reset_envs`: learner, normalisers, loop key,
        window."""
        learner_key, _, loop_key = _init_keys(key)
        obs_size, global_size = self.env.observation_size, self.env.global_state_size
        algorithm = self.algorithm_for(settings)
        learner = algorithm.init(learner_key, obs_size, global_size + self.num_agents)
        return TrainState(
            settings=settings,
            learner=learner,
            normalizers=init_normalizers(obs_size, global_size),
            env_state=env_state,
            key=loop_key,
            iteration=jnp.zeros((), jnp.int32),
            window=init_window(algorithm.metric_names),
        )

    def iteration(self, state: TrainState) -> tuple[TrainState, dict[str, Any]]:
        """One rollout-update cycle (Algorithm 1, lines 6-35)."""
        train, algorithm = self.config.train, self.algorithm_for(state.settings)
        key, rollout_key, update_key = jax.random.split(state.key, 3)
        env_state, transitions, tally = collect_rollout(
            self.batched_env,
            algorithm,
            state.learner.actor_params,
            state.normalizers.obs,
            state.env_state,
            rollout_key,
            train.rollout_length,
        )
        batch, normalizers = build_batch(
            algorithm, state.learner.critic_params, state.normalizers, transitions, train
        )
        learner, learner_metrics = algorithm.update(state.learner, batch, update_key)
        if set(learner_metrics) != set(algorithm.metric_names):
            raise ValueError(
                f"{algorithm.name}: update returned {sorted(learner_metrics)}, "
                f"declared {sorted(algorithm.metric_names)}"
            )
        normalizers = update_observation_stats(normalizers, transitions, train)
        std = policy_std(learner.actor_params, train.min_log_std, train.max_log_std)
        window, point, emit = advance_window(
            state.window,
            tally,
            learner_metrics,
            learner.lagrange,
            std,
            self.steps_per_iteration,
            train.curve_every_env_steps,
        )
        finite = {name: jnp.all(jnp.isfinite(v)) for name, v in learner_metrics.items()}
        finite.update(
            actor_params=_all_finite(learner.actor_params),
            critic_params=_all_finite(learner.critic_params),
            lambda_c=jnp.isfinite(learner.lagrange),
            normalizers=_all_finite(normalizers),
        )
        metrics = {
            "iteration": state.iteration,
            "learner": learner_metrics,
            "lambda_c": learner.lagrange,
            "policy_std": std,
            "rollout_reward": jnp.mean(transitions.reward),
            "rollout_cost": jnp.mean(transitions.cost),
            "episodes": tally._asdict(),
            "curve": point,
            "curve_emit": emit,
            "finite": finite,
        }
        next_state = TrainState(
            settings=state.settings,
            learner=learner,
            normalizers=normalizers,
            env_state=env_state,
            key=key,
            iteration=state.iteration + 1,
            window=window,
        )
        return next_state, metrics

    def run(self, state: TrainState, num_iterations: int) -> tuple[TrainState, dict[str, Any]]:
        """`num_iterations` iterations under one `lax.scan`; metrics stacked `[n, ...]`."""
        return jax.lax.scan(
            lambda carry, _: self.iteration(carry), state, None, length=num_iterations
        )


def make_train(config: RunConfig, env: Any = None) -> Callable[[Array], tuple[TrainState, Any]]:
    """`train(key) -> (final TrainState, per-iteration metrics)` for the whole budget.

    Pure and jittable (`jax.jit(make_train(config))(key)`, or vmapped over keys); it runs
    config.train.num_iterations iterations and touches neither files nor the database.
    """
    program = TrainingProgram(config, env)
    num_iterations = config.train.num_iterations

    def train(key: Array) -> tuple[TrainState, Any]:
        # Opaque to XLA as the Trainer's state argument is: constant settings folded into
        # the program would make it another program than the chunked one.
        settings = jax.lax.optimization_barrier(traced_settings(config))
        return program.run(program.init(key, settings), num_iterations)

    return train


def make_member_policy_apply(config: RunConfig) -> Callable[[MemberPolicy, Array], Array]:
    """Deterministic evaluation policy of any member of `config`'s run batch:
    (MemberPolicy, obs [..., A, O]) -> mean action [..., A, act] (unclipped; the
    environment clips), the member's TASRP switches traced as in training, so that members
    of different switches evaluate in one vmapped program (`tasrp.training.evaluate`).

    Jitted, so every caller traces the same nested program into an evaluation rollout and
    the compile cache serves them all."""
    program_config = batch_config(config)

    def policy_apply(policy: MemberPolicy, obs: Array) -> Array:
        algorithm = build_algorithm(program_config, policy.switches)
        params = policy.params
        return algorithm.policy(params.actor_params, normalize(params.obs_stats, obs), obs).mean

    return jax.jit(policy_apply)


def make_policy_apply(config: RunConfig) -> Callable[[PolicyParams, Array], Array]:
    """`make_member_policy_apply` with config's own switches: (PolicyParams, obs [..., A, O])
    -> mean action [..., A, act] of a run of `config` (jitted)."""
    member_apply = make_member_policy_apply(config)
    switches = tasrp_switches(config.tasrp)

    def policy_apply(params: PolicyParams, obs: Array) -> Array:
        return member_apply(MemberPolicy(params, switches), obs)

    return jax.jit(policy_apply)


def _state_template(config: RunConfig) -> TrainState:
    """Shapes and dtypes of a run's TrainState without its env state (the first of its
    `checkpoint_parts`), that of its batch program (`batch_config(config)`, on which the job
    trains every run), computed without running."""
    program = TrainingProgram(batch_config(config))
    return jax.eval_shape(lambda key: checkpoint_parts(program.init(key))[0], seed_key(0))


def load_policy(path: Any, config: RunConfig) -> PolicyParams:
    """The evaluation policy of a run's checkpoint (the state without its env state,
    `checkpoint_parts`, saved with `save_checkpoint`)."""
    return Trainer.policy_params(load_checkpoint(path, _state_template(config)))


def policy_template(config: RunConfig) -> PolicyParams:
    """Shapes and dtypes of the evaluation policy a run of `config` trains."""
    return Trainer.policy_params(_state_template(config))


def save_policy(path: str | os.PathLike[str], params: PolicyParams) -> Path:
    """Write a run's evaluation policy (actor parameters and observation statistics) as a
    policy file: the checkpoint format (`tasrp.training.checkpoint`) of the PolicyParams
    pytree, written atomically. Returns the path."""
    return save_checkpoint(path, params)


def load_policy_file(path: str | os.PathLike[str], config: RunConfig) -> PolicyParams:
    """The policy file at `path` (`save_policy`) of a run of `config`.

    Raises CheckpointError (one line) on a file that is not a policy file or whose
    structure (algorithm, layer sizes) is not that of `config`'s policy; OSError when it
    cannot be read."""
    what = f"the policy of this {config.algorithm} run's config"
    return load_checkpoint(path, policy_template(config), what)


def _first_divergence(
    metrics: dict[str, Any], steps_per_iteration: int, batched: bool
) -> TrainingDivergedError | None:
    names = sorted(metrics["finite"])
    flags = np.stack([np.asarray(metrics["finite"][name]) for name in names], axis=-1)
    iterations = np.asarray(metrics["iteration"])
    if not batched:
        flags, iterations = flags[None], iterations[None]
    bad = ~flags.all(axis=-1)  # [M, n]
    if not bad.any():
        return None
    first_step = int(np.argmax(bad.any(axis=0)))
    member = int(np.argmax(bad[:, first_step]))
    iteration = int(iterations[member, first_step])
    quantities = [n for n, ok in zip(names, flags[member, first_step], strict=True) if not ok]
    return TrainingDivergedError(
        iteration,
        (iteration + 1) * steps_per_iteration,
        quantities,
        member if batched else None,
    )


def reported_metric_names(config: RunConfig) -> tuple[str, ...]:
    """The learner metrics a run of `config` reports (a TASRP ablation: its own flags')."""
    return build_algorithm(config).reported_metrics


def _restrict(metrics: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """Chunk metrics with the learner metrics (and their curve columns) cut to `names`."""
    dropped = set(metrics["learner"]) - set(names)
    if not dropped:
        return metrics
    return {
        **metrics,
        "learner": {k: v for k, v in metrics["learner"].items() if k not in dropped},
        "curve": {k: v for k, v in metrics["curve"].items() if k not in dropped},
    }


class Trainer:
    """Chunked driver for the worker: jitted chunks, divergence checks, policy extraction.

    Single run: `init(key)`, `run_chunk(state, n)`. A run batch in one program:
    `init_batch(configs)`, `run_chunk_batch(state, n)` (every leaf gains a leading [M] axis;
    `member_states` / `stack_members` convert, `member_metrics` picks one member's). `config`
    is any member's; each distinct n compiles once.
    """

    def __init__(self, config: RunConfig, env: Any = None) -> None:
        self.config = config
        self.program = TrainingProgram(config, env)
        self.algorithm = self.program.algorithm
        self.batch_key = batch_key(config)
        # The env reset is compiled apart from the learner init: it is the larger program
        # and the same for every algorithm on one env and batch (the compile cache serves it).
        self._reset_envs = jax.jit(self.program.reset_envs)
        self._init_around = jax.jit(self.program.init_around)
        self._reset_envs_batch = jax.jit(jax.vmap(self.program.reset_envs))
        self._init_around_batch = jax.jit(jax.vmap(self.program.init_around))
        self._chunks: dict[tuple[int, bool], Any] = {}
        self._policy_apply = make_policy_apply(config)
        # Any member's evaluation policy (`member_policy`): one program for the batch.
        self.member_policy_apply = make_member_policy_apply(config)

    @property
    def steps_per_iteration(self) -> int:
        return self.program.steps_per_iteration

    @property
    def num_iterations(self) -> int:
        """Iterations of the whole budget (config.train.num_iterations)."""
        return self.config.train.num_iterations

    def env_steps(self, state: TrainState) -> int | list[int]:
        """Environment transitions done so far (per member for a batch)."""
        iterations = np.asarray(state.iteration)
        if iterations.ndim:
            return [int(i) * self.steps_per_iteration for i in iterations]
        return int(iterations) * self.steps_per_iteration

    def init(self, key: Array) -> TrainState:
        """`TrainingProgram.init(key)` of the trainer's config, as two compiled programs
        (reset, then the rest)."""
        settings = traced_settings(self.config)
        return self._init_around(key, self._reset_envs(key, settings), settings)

    def init_batch(self, configs: list[RunConfig], keys: Array | None = None) -> TrainState:
        """Initial states of the members `configs` (each with the trainer's batch key),
        stacked on a leading axis [M]; member i's root key is keys[i] (default:
        `seed_key(configs[i].seed)`), so it starts as the run trained alone."""
        for index, config in enumerate(configs):
            if batch_key(config) != self.batch_key:
                raise ValueError(
                    f"member {index} ({config.algorithm}, seed {config.seed}) is not of this "
                    "batch: its batch_key differs (it differs in an untraced field)"
                )
        if keys is None:
            keys = jnp.stack([seed_key(config.seed) for config in configs])
        settings = Trainer.stack_members([traced_settings(config) for config in configs])
        return self._init_around_batch(keys, self._reset_envs_batch(keys, settings), settings)

    def state_template(self, batch_size: int | None = None) -> Any:
        """Shapes and dtypes of a state (of a batch of `batch_size`), computed without running
        (for `load_checkpoint`)."""
        if batch_size is None:
            return jax.eval_shape(self.program.init, seed_key(0))
        keys = jax.ShapeDtypeStruct((batch_size, 2), jnp.uint32)
        settings = jax.eval_shape(lambda: traced_settings(self.config))
        stacked = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct((batch_size, *x.shape), x.dtype), settings
        )
        return jax.eval_shape(jax.vmap(self.program.init), keys, stacked)

    def checkpoint_templates(self) -> tuple[TrainState, EnvCheckpoint]:
        """Shapes and dtypes of a single run's `checkpoint_parts` (for `load_checkpoint`)."""
        return jax.eval_shape(checkpoint_parts, self.state_template())

    def resume(self, state: TrainState, envs: EnvCheckpoint | None) -> TrainState:
        """The single-run state to continue from, given a checkpoint's parts: `state`
        with `envs` when they belong to its iteration (the run then continues exactly as
        an uninterrupted one), else with its B envs reset from a key folded out of its loop
        key. The loop's key stream, learner and curve window are unchanged, so such a run
        differs from an uninterrupted one only in the episodes the reset cut short."""
        if envs is not None and int(envs.iteration) == int(state.iteration):
            return state.replace(env_state=envs.env_state)
        key = jax.random.fold_in(state.key, _RESUME_RESET_DATA)
        return state.replace(env_state=self._reset_envs(key, state.settings))

    def chunk_function(self, num_iterations: int, batched: bool = False) -> Any:
        """The jitted chunk `state -> (state, metrics)` (exposed for benchmarks: `.lower`)."""
        cache_key = (num_iterations, batched)
        if cache_key not in self._chunks:

            def run(state: TrainState) -> tuple[TrainState, Any]:
                return self.program.run(state, num_iterations)

            self._chunks[cache_key] = jax.jit(jax.vmap(run) if batched else run)
        return self._chunks[cache_key]

    def _run(self, state: TrainState, num_iterations: int, batched: bool):
        if num_iterations < 1:
            raise ValueError(f"num_iterations must be >= 1, got {num_iterations}")
        new_state, metrics = self.chunk_function(num_iterations, batched)(state)
        metrics = jax.device_get(metrics)
        error = _first_divergence(metrics, self.steps_per_iteration, batched)
        if error is not None:
            raise error
        return new_state, metrics

    def run_chunk(self, state: TrainState, num_iterations: int) -> tuple[TrainState, Any]:
        """Advance one run of the trainer's config by `num_iterations`; metrics are numpy
        arrays `[n, ...]`, the learner's those the config reports.

        Raises TrainingDivergedError naming the first iteration and the non-finite quantities.
        """
        new_state, metrics = self._run(state, num_iterations, batched=False)
        return new_state, _restrict(metrics, self.algorithm.reported_metrics)

    def run_chunk_batch(self, state: TrainState, num_iterations: int) -> tuple[TrainState, Any]:
        """`run_chunk` for a run batch; metrics `[M, n, ...]` with the learner metrics of the
        whole family (`member_metrics` gives one member's own). A TrainingDivergedError's
        seed_index is the first diverging member's index."""
        return self._run(state, num_iterations, batched=True)

    def member_metrics(self, metrics: Any, index: int, config: RunConfig) -> Any:
        """Member `index`'s metrics out of `run_chunk_batch`'s, its learner metrics those
        `config` (the member's) reports."""
        one = jax.tree_util.tree_map(lambda x: x[index], metrics)
        return _restrict(one, reported_metric_names(config))

    @staticmethod
    def member_states(state: TrainState) -> list[TrainState]:
        """Split a batch into one state per member."""
        count = int(np.asarray(state.iteration).shape[0])
        return [jax.tree_util.tree_map(lambda x, i=i: x[i], state) for i in range(count)]

    @staticmethod
    def stack_members(states: list[Any]) -> Any:
        """Inverse of `member_states` (any list of equal pytrees)."""
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)

    @staticmethod
    def policy_params(state: TrainState) -> PolicyParams:
        return PolicyParams(state.learner.actor_params, state.normalizers.obs)

    def policy_apply(self, params: PolicyParams, obs: Array) -> Array:
        """Mean action `[..., 2, 4]` for observations `[..., 2, 55]` of the trainer's config
        (jitted)."""
        return self._policy_apply(params, obs)

    @staticmethod
    def member_policy(state: TrainState) -> MemberPolicy:
        """A member's evaluation policy for `member_policy_apply`: its policy parameters and
        the switches it trained with."""
        return MemberPolicy(Trainer.policy_params(state), state.settings.switches)

    def curve_rows(self, metrics: Any) -> list[tuple[int, str, float]]:
        """(env_step, metric, value) rows of one run's chunk metrics (`run_chunk`'s or
        `member_metrics`')."""
        return curve_rows(metrics, self.steps_per_iteration)
