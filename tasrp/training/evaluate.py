"""Evaluation protocol of a trained policy (paper section 5.2, SPEC §6).

Per validation scenario (`config.eval.scenarios`): `rounds` x `instances` episodes with the
deterministic mean action. Round r of scenario s uses the key
`fold_in(fold_in(protocol_key, s), r)` with s the scenario's index in
`VALIDATION_SCENARIOS` (so a scenario's numbers do not depend on which others are evaluated);
`protocol_key` is `PRNGKey(eval.seed)` on the test protocol and
`fold_in(PRNGKey(eval.seed), VALIDATION_STREAM)` on the validation protocol, so the two
protocols draw from disjoint streams even with one seed (docs/evaluation.md "Protocols");
instance i of the round resets from `split(round_key, instances)[i]`. Every instance runs
without auto-reset (`env.transition`) to its first termination or the time limit; a
per-instance `finished` mask freezes its statistics after that step.

    result = evaluate_policy(config, trainer.policy_params(state), trainer.policy_apply)
    result.rows            # list[EvaluationRow], scenario-major, rounds ascending
    result.trajectories    # {scenario: Trajectory} (instance 0 of round 0)
    tasrp.trajectory.save_trajectory(path, result.trajectories["gate"])
    for per_member in evaluate_scenarios([config_a, config_b], [policy_a, policy_b], apply):
        per_member[0].rows  # one scenario's rows of the first run, evaluated on next()

Metric definitions and the trajectory file format: docs/evaluation.md.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tasrp.config import (
    TEST_PROTOCOL,
    VALIDATION_PROTOCOL,
    VALIDATION_SCENARIOS,
    EvalConfig,
    RunConfig,
    untraced_env,
)
from tasrp.contract import EvaluationRow
from tasrp.env.observation import observation_noise_std
from tasrp.env.params import SCENARIOS, EnvParams
from tasrp.training.episode_stats import (
    EpisodeStats,
    accumulate,
    initial_stats,
    round_metrics,
    step_outcome,
)
from tasrp.trajectory import Trajectory

Array = jax.Array
PolicyApply = Callable[[Any, Array], Array]  # (params, obs [..., 2, 55]) -> mean [..., 2, 4]
EvaluationKey = tuple[EnvParams, EvalConfig]

# Folded into the eval seed's key on the validation protocol (any fixed value outside the
# scenario indices 0-2 would do: "VAL" in ASCII).
VALIDATION_STREAM = 0x56414C

# On the CPU a rollout program covers at most this many episodes (SPEC section 9: jaxlib
# 0.10.2 never returns from a while loop over 512 vmapped MJX envs, CPU idle, even with the
# scheduler flag that fixes the training scan); the GPU runs a scenario's episodes at once.
CPU_ROLLOUT_EPISODES = 256


@dataclass(frozen=True)
class EvaluationResult:
    """rows: one EvaluationRow per (scenario, round); trajectories: one per scenario."""

    rows: list[EvaluationRow]
    trajectories: dict[str, Trajectory]


def protocol_key(seed: int, protocol: str = TEST_PROTOCOL) -> Array:
    """The raw PRNG key `[2]` every episode key of a protocol derives from."""
    key = jax.random.PRNGKey(seed)
    if protocol == VALIDATION_PROTOCOL:
        return jax.random.fold_in(key, VALIDATION_STREAM)
    if protocol != TEST_PROTOCOL:
        raise ValueError(f"unknown evaluation protocol {protocol!r}")
    return key


def round_keys(seed: int, scenario: str, rounds: int, protocol: str = TEST_PROTOCOL) -> Array:
    """Raw PRNG keys `[rounds, 2]` of a scenario's rounds (see the module docstring)."""
    base = jax.random.fold_in(protocol_key(seed, protocol), VALIDATION_SCENARIOS.index(scenario))
    return jnp.stack([jax.random.fold_in(base, r) for r in range(rounds)])


def _dynamics_params(env_params: EnvParams) -> EnvParams:
    """The env parameters with the scenario and the observation noise normalised:
    `transition` reads neither (a scenario is a layout distribution, drawn only when an
    episode starts; the noise stds travel in the env state, `info["noise_std"]`) and
    evaluation's reset takes both as arguments, so runs and scenarios that differ only
    there share one compiled rollout and one compiled reset."""
    return untraced_env(env_params).replace(scenario="mixed")


@functools.lru_cache(maxsize=8)
def _reset_program(env_params: EnvParams, instances: int) -> Callable[..., Any]:
    """Jitted `(round keys [R, 2], scenario index into SCENARIOS [], noise stds [4]) ->
    Brax states [R * N]` (round-major) of `env_params` (`_dynamics_params`)."""
    from tasrp.env import PursuitEnv

    env = PursuitEnv(env_params)

    def reset(keys: Array, scenario: Array, noise_std: Array) -> Any:
        instance_keys = jax.vmap(lambda key: jax.random.split(key, instances))(keys)
        flat = instance_keys.reshape(-1, instance_keys.shape[-1])
        return jax.vmap(env.reset, in_axes=(0, None, None))(flat, scenario, noise_std)

    return jax.jit(reset)


@functools.lru_cache(maxsize=8)
def _rollout_program(
    env_params: EnvParams, policy_apply: PolicyApply, single: bool
) -> Callable[..., Any]:
    """Jitted `(policies stacked [M, ...], states [M, B]) -> (EpisodeStats [M, B],
    trajectories of each member's env 0 [M, ...])`: the members of a run batch in one
    program, each on its own states; `single` (M = 1): one run's rollout unbatched, which
    compiles faster than a batch of one.

    One program for the M policies: each step's kernels cover M x B envs, which on a
    latency-bound GPU costs less than M steps of B (docs/BENCHMARKS.md
    `batch_throughput_gpu`). The while loop runs until every member's episodes have ended,
    and `accumulate` leaves ended episodes unchanged. Cached per (dynamics, policy
    function) so that a worker process compiles it once for all runs and scenarios that
    share them.
    """
    rollout = _rollout(env_params, policy_apply)
    if not single:
        return jax.jit(jax.vmap(rollout))

    def one(policy: Any, states: Any) -> Any:
        result = rollout(_member(policy, 0), _member(states, 0))
        return jax.tree.map(lambda leaf: leaf[None], result)

    return jax.jit(one)


def _rollout(env_params: EnvParams, policy_apply: PolicyApply) -> Callable[..., Any]:
    """One member's rollout, which `_rollout_program` vmaps: `(policy, states [B])`."""
    from tasrp.env import PursuitEnv

    env = PursuitEnv(env_params)
    horizon = env_params.episode_actions
    transition = jax.vmap(env.transition)

    def rollout(policy_params: Any, state: Any) -> tuple[EpisodeStats, dict[str, Array]]:
        """Also uav_pos [H + 1, 2, 3], target_pos [H + 1, 3] of env 0 from its start; rows
        past its end hold its motion after termination (the caller cuts them).

        A while loop rather than a fixed-length scan: it leaves as soon as every episode
        has ended, with the statistics the full scan would give.
        """
        batch = state.done.shape[0]
        uav = jnp.zeros((horizon + 1, 2, 3)).at[0].set(state.info["uav_pos"][0])
        target = jnp.zeros((horizon + 1, 3)).at[0].set(state.info["target_pos"][0])

        def running(carry: tuple) -> Array:
            t, _, stats, _, _ = carry
            return (t < horizon) & ~jnp.all(stats.finished)

        def step(carry: tuple) -> tuple:
            t, state, stats, uav, target = carry
            state, _ = transition(state, policy_apply(policy_params, state.obs))
            stats = accumulate(stats, step_outcome(state))
            uav = uav.at[t + 1].set(state.info["uav_pos"][0])
            target = target.at[t + 1].set(state.info["target_pos"][0])
            return t + 1, state, stats, uav, target

        carry = (jnp.asarray(0, jnp.int32), state, initial_stats((batch,)), uav, target)
        _, _, stats, uav, target = jax.lax.while_loop(running, step, carry)
        return stats, {"uav_pos": uav, "target_pos": target}

    return rollout


@jax.jit
def _members_of(states: list[Any], which: Array) -> Any:
    """States `[M, ...]` whose member m is `states[which[m]]` (one program, not an op per
    leaf of the Brax state)."""
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *states)
    return jax.tree.map(lambda leaf: leaf[which], stacked)


def _member(tree: Any, m: int) -> Any:
    """Member m of a pytree whose leaves lead with the member axis."""
    return jax.tree.map(lambda leaf: leaf[m], tree)


class ScenarioEvaluator:
    """The evaluation of policies of one configuration's protocol on its validation
    scenarios.

    A scenario's initial states come from a reset of the run's env with that scenario
    forced (its index passed to `PursuitEnv.reset`) and each member's observation noise;
    one compiled reset (`_reset_program`) and one compiled rollout (`_rollout_program`)
    serve every scenario and every member of a run batch.
    """

    def __init__(self, config: RunConfig, policy_apply: PolicyApply) -> None:
        self.config = config
        self._dynamics = _dynamics_params(config.env)
        self._policy_apply = policy_apply

    def initial_states(self, scenario: str, noise_stds: Array | None = None) -> Any:
        """Brax states `[rounds * instances]` (round-major) that start a scenario's episodes
        under config's noise; with `noise_stds` `[M, 4]`, states `[M, rounds * instances]`,
        member m's observed with noise of stds `noise_stds[m]` (one reset per distinct
        noise: the members' episodes are the same, only their observations differ)."""
        evaluation = self.config.eval
        reset = _reset_program(self._dynamics, evaluation.instances)
        keys = round_keys(evaluation.seed, scenario, evaluation.rounds, evaluation.protocol)
        index = jnp.asarray(SCENARIOS.index(scenario), jnp.int32)
        if noise_stds is None:
            return reset(keys, index, observation_noise_std(self.config.env))
        distinct, member_noise = np.unique(np.asarray(noise_stds), axis=0, return_inverse=True)
        states = [reset(keys, index, jnp.asarray(stds, jnp.float32)) for stds in distinct]
        return _members_of(states, jnp.asarray(member_noise.ravel(), jnp.int32))

    def episodes(
        self, scenario: str, policy_params: Any
    ) -> tuple[EpisodeStats, dict[str, np.ndarray], Any]:
        """Run a scenario's episodes of one policy under config's noise: (EpisodeStats
        `[rounds, instances]` as numpy, the uncut path of round 0 instance 0, the initial
        states `[rounds * instances]`)."""
        stacked = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], policy_params)
        [(stats, path)], initial = self.group_episodes(
            scenario, stacked, observation_noise_std(self.config.env)[None]
        )
        return stats, path, _member(initial, 0)

    def group_episodes(
        self, scenario: str, stacked_params: Any, noise_stds: Array
    ) -> tuple[list[tuple[EpisodeStats, dict[str, np.ndarray]]], Any]:
        """`episodes` of M policies (params stacked `[M, ...]`), member m observing with noise
        of stds `noise_stds[m]` (`[M, 4]`), in one program: ([(EpisodeStats
        `[rounds, instances]`, path)] per member, initial states `[M, rounds * instances]`)."""
        initial = self.initial_states(scenario, noise_stds)
        program = _rollout_program(self._dynamics, self._policy_apply, len(noise_stds) == 1)
        stats, path = _in_pieces(program, stacked_params, initial)
        per_member = [
            (self._by_round(_member(stats, m)), _member(path, m))
            for m in range(len(noise_stds))
        ]
        return per_member, initial

    def _by_round(self, stats: EpisodeStats) -> EpisodeStats:
        """Leaves `[rounds * instances]` (round-major) as numpy `[rounds, instances]`."""
        shape = (self.config.eval.rounds, self.config.eval.instances)
        return EpisodeStats(*(np.asarray(leaf).reshape(shape) for leaf in stats))

    def scenario(self, scenario: str, policy_params: Any) -> tuple[list[EvaluationRow], Trajectory]:
        """Evaluate one scenario: its `rounds` rows and the trajectory of round 0, instance 0."""
        return self.scenario_result(scenario, *self.episodes(scenario, policy_params))

    def scenario_result(
        self, scenario: str, stats: EpisodeStats, path: dict[str, np.ndarray], initial: Any
    ) -> tuple[list[EvaluationRow], Trajectory]:
        """A scenario's rows and trajectory from one policy's episodes (`episodes`' three
        values)."""
        evaluation = self.config.eval
        dt = self.config.env.action_dt
        rows = [
            EvaluationRow(
                scenario=scenario,
                round=r,
                **round_metrics(EpisodeStats(*(leaf[r] for leaf in stats)), dt),
            )
            for r in range(evaluation.rounds)
        ]
        first = EpisodeStats(*(leaf[0, 0] for leaf in stats))
        obstacles = np.asarray(initial.info["obstacles"][0])
        return rows, _trajectory(scenario, first, path, obstacles, self.config)


def _in_pieces(
    program: Callable[..., Any], policy_params: Any, initial: Any
) -> tuple[EpisodeStats, dict[str, np.ndarray]]:
    """`program(policy_params, initial)` as numpy, on the CPU over consecutive pieces of at
    most CPU_ROLLOUT_EPISODES of the states `[M, B]` (along B): the statistics (leaves
    `[M, B]`) concatenated in order, the paths of the first piece's env 0 (env 0 of the
    whole). Episodes are independent, so each keeps its outcome; sums over its steps may
    differ in the last float bits, as a smaller batch's kernels sum in another order."""
    episodes = initial.done.shape[-1]
    if jax.default_backend() != "cpu" or episodes <= CPU_ROLLOUT_EPISODES:
        return jax.device_get(program(policy_params, initial))
    pieces = [
        jax.device_get(program(
            policy_params,
            jax.tree.map(lambda leaf, s=start: leaf[:, s:s + CPU_ROLLOUT_EPISODES], initial),
        ))
        for start in range(0, episodes, CPU_ROLLOUT_EPISODES)
    ]
    piece_stats = [piece[0] for piece in pieces]
    stats = EpisodeStats(*(
        np.concatenate(leaves, axis=-1) for leaves in zip(*piece_stats, strict=True)
    ))
    return stats, pieces[0][1]


def _trajectory(
    scenario: str,
    stats: EpisodeStats,
    path: dict[str, np.ndarray],
    obstacles: np.ndarray,
    config: RunConfig,
) -> Trajectory:
    points = int(stats.length) + 1
    if bool(stats.collision_uav):
        outcome = "collision"
    elif bool(stats.crash_obstacle):
        outcome = "obstacle"
    elif bool(stats.crash_boundary):
        outcome = "boundary"
    else:
        outcome = "truncated"
    return Trajectory(
        scenario=scenario,
        uav_pos=np.asarray(path["uav_pos"][:points], np.float32),
        target_pos=np.asarray(path["target_pos"][:points], np.float32),
        obstacles=np.asarray(obstacles, np.float32),
        captured=bool(stats.captured_any),
        outcome=outcome,
        action_dt=float(config.env.action_dt),
        arena_radius=float(config.env.arena_radius),
        arena_height=float(config.env.z_max),
    )


def evaluation_key(config: RunConfig) -> EvaluationKey:
    """What runs evaluated in one program must share: the env's dynamics (scenario and
    noise normalised, `_dynamics_params`) and the evaluation protocol. The members of a run
    batch with equal `config.eval` share it; their policies and noise may differ."""
    return _dynamics_params(config.env), config.eval


def evaluate_scenarios(
    configs: Sequence[RunConfig], policy_params: Sequence[Any], policy_apply: PolicyApply
) -> Iterator[list[EvaluationResult]]:
    """The protocol of `config.eval` on the policies of runs of equal `evaluation_key`
    (member m: `configs[m]`, whose observation noise it sees, and `policy_params[m]`, for
    `policy_apply`), one scenario at a time: yields, per scenario of `config.eval.scenarios`
    in order, one EvaluationResult per member holding that scenario's rows (rounds
    ascending) and trajectory. A scenario is evaluated only when the next value is asked
    for, so a caller can record each one before the next runs.

    Every member runs on the same episodes in one vmapped program per scenario
    (`_rollout_program`): member m's results are those it gets alone up to the order in
    which batched matmuls sum. Raises ValueError for configs of different evaluation keys.
    """
    key = evaluation_key(configs[0])
    if any(evaluation_key(config) != key for config in configs):
        raise ValueError("runs evaluated together must share env dynamics and protocol")
    evaluator = ScenarioEvaluator(configs[0], policy_apply)
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *policy_params)
    noise_stds = jnp.stack([observation_noise_std(config.env) for config in configs])
    for scenario in configs[0].eval.scenarios:
        episodes, initial = evaluator.group_episodes(scenario, stacked, noise_stds)
        per_member = [
            evaluator.scenario_result(scenario, stats, path, _member(initial, m))
            for m, (stats, path) in enumerate(episodes)
        ]
        yield [EvaluationResult(rows, {scenario: trajectory}) for rows, trajectory in per_member]


def evaluate_policies(
    configs: Sequence[RunConfig], policy_params: Sequence[Any], policy_apply: PolicyApply
) -> list[EvaluationResult]:
    """`evaluate_scenarios` gathered: per member its rows (scenario-major, rounds ascending)
    and one trajectory per scenario."""
    results = [EvaluationResult([], {}) for _ in policy_params]
    for per_member in evaluate_scenarios(configs, policy_params, policy_apply):
        for result, scenario_result in zip(results, per_member, strict=True):
            result.rows.extend(scenario_result.rows)
            result.trajectories.update(scenario_result.trajectories)
    return results


def evaluate_policy(
    config: RunConfig, policy_params: Any, policy_apply: PolicyApply
) -> EvaluationResult:
    """Run the protocol of `config.eval` on the policy; rows scenario-major, rounds ascending.

    policy_params / policy_apply: e.g. `Trainer.policy_params(state)` and
    `Trainer.policy_apply` (or `tasrp.training.train.make_policy_apply(config)`); the apply gets
    observations `[B, 2, 55]` and must return the mean action `[B, 2, 4]`.
    """
    [result] = evaluate_policies([config], [policy_params], policy_apply)
    return result


def _evaluate_stored(config: RunConfig, params: Any) -> EvaluationResult:
    """`evaluate_policy` of a run's stored PolicyParams through its batch's member policy
    (`make_member_policy_apply`, the switches of `config`): the program the job evaluated it
    with, so a run evaluated alone re-evaluates to its recorded rows on the same device."""
    from tasrp.training.train import MemberPolicy, make_member_policy_apply, traced_settings

    member = MemberPolicy(params, traced_settings(config).switches)
    [result] = evaluate_policies([config], [member], make_member_policy_apply(config))
    return result


def evaluate_checkpoint(
    config: RunConfig, checkpoint_path: str | os.PathLike[str]
) -> EvaluationResult:
    """`evaluate_policy` on the TrainState saved at `checkpoint_path` by a run of `config`."""
    from tasrp.training.train import load_policy

    return _evaluate_stored(config, load_policy(checkpoint_path, config))


def evaluate_policy_file(
    config: RunConfig, policy_path: str | os.PathLike[str]
) -> EvaluationResult:
    """`evaluate_policy` of `config.eval` on the policy file (`save_policy`) of a run of
    `config`; raises CheckpointError on a file that is not that run's policy."""
    from tasrp.training.train import load_policy_file

    return _evaluate_stored(config, load_policy_file(policy_path, config))
