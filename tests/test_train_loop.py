"""The chunked training loop on the real pursuit env at toy sizes: determinism, exact resume
from a checkpoint, vmapped seeds, divergence errors, the curve cadence, policy extraction."""

import dataclasses
import gzip
import os

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tinytrain import (
    BATCH,
    SHARED_PROGRAMS,
    STEPS_PER_ITERATION,
    assert_close_trees,
    tiny_config,
    tiny_trainer,
)

from tasrp.algos.running_stats import normalize
from tasrp.env.pursuit import CARRIED_PHYSICS
from tasrp.training.checkpoint import CheckpointError, state_to_bytes
from tasrp.training.train import (
    Trainer,
    TrainingDivergedError,
    checkpoint_parts,
    load_checkpoint,
    load_policy,
    load_policy_file,
    make_train,
    save_checkpoint,
    save_policy,
    seed_key,
)

# The toy config and its one Trainer, shared with tests/test_run_batch.py: tests/tinytrain.py.
pytestmark = SHARED_PROGRAMS


@pytest.fixture(scope="module")
def trainer():
    return tiny_trainer()


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True)
    )


def test_same_key_gives_identical_parameters_and_training_moves_them(trainer):
    first, metrics = trainer.run_chunk(trainer.init(seed_key(3)), 2)
    second, _ = trainer.run_chunk(trainer.init(seed_key(3)), 2)
    assert leaves_equal(first, second)
    other, _ = trainer.run_chunk(trainer.init(seed_key(4)), 2)
    assert not leaves_equal(first.learner.actor_params, other.learner.actor_params)
    initial = trainer.init(seed_key(3))
    assert not leaves_equal(first.learner.actor_params, initial.learner.actor_params)
    assert int(first.iteration) == 2 and trainer.env_steps(first) == 2 * STEPS_PER_ITERATION
    np.testing.assert_array_equal(metrics["iteration"], [0, 1])
    assert trainer.chunk_function(2)._cache_size() == 1  # no retrace between chunks


def save_parts(directory, state):
    """Both checkpoint parts of `state`, as workers save them (tasrp.training.job.save_member)."""
    kept, envs = checkpoint_parts(state)
    kept_path = save_checkpoint(directory / "kept.ckpt", kept)
    return kept_path, save_checkpoint(directory / "envs.ckpt", envs)


def test_resume_from_checkpoint_reproduces_the_uninterrupted_run(trainer, tmp_path):
    uninterrupted, metrics_a = trainer.run_chunk(trainer.init(seed_key(5)), 2)
    uninterrupted, metrics_b = trainer.run_chunk(uninterrupted, 2)

    state, _ = trainer.run_chunk(trainer.init(seed_key(5)), 2)
    kept_path, envs_path = save_parts(tmp_path, state)
    del state
    kept_template, envs_template = trainer.checkpoint_templates()
    resumed = trainer.resume(
        load_checkpoint(kept_path, kept_template), load_checkpoint(envs_path, envs_template)
    )
    resumed, metrics_resumed = trainer.run_chunk(resumed, 2)

    assert leaves_equal(resumed, uninterrupted)
    assert leaves_equal(metrics_resumed, metrics_b)
    np.testing.assert_array_equal(metrics_resumed["iteration"], [2, 3])
    # The whole budget in one jitted call (make_train) is the same run again.
    whole, whole_metrics = jax.jit(make_train(tiny_config()))(seed_key(5))
    assert leaves_equal(whole.learner, uninterrupted.learner)
    np.testing.assert_array_equal(
        whole_metrics["learner"]["actor_loss"],
        np.concatenate([metrics_a["learner"]["actor_loss"], metrics_b["learner"]["actor_loss"]]),
    )


def test_resume_without_the_env_part_resets_the_envs_and_keeps_the_rest(trainer, tmp_path):
    state, _ = trainer.run_chunk(trainer.init(seed_key(5)), 2)
    uninterrupted, _ = trainer.run_chunk(state, 2)
    kept_path, envs_path = save_parts(tmp_path, state)
    kept_template, envs_template = trainer.checkpoint_templates()
    kept = load_checkpoint(kept_path, kept_template)
    assert kept.env_state is None

    reset = trainer.resume(kept, None)
    steps = np.asarray(state.env_state.info["step"])  # the step counters the cut episodes had
    assert steps.any() and not np.asarray(reset.env_state.info["step"]).any()
    assert leaves_equal(checkpoint_parts(reset)[0], checkpoint_parts(state)[0])
    # deterministic: the same checkpoint resets to the same envs
    assert leaves_equal(trainer.resume(kept, None).env_state, reset.env_state)
    # an env part of another iteration is not used
    older = load_checkpoint(envs_path, envs_template)._replace(iteration=jnp.asarray(1, jnp.int32))
    assert leaves_equal(trainer.resume(kept, older).env_state, reset.env_state)

    resumed, _ = trainer.run_chunk(reset, 2)
    assert int(resumed.iteration) == 4
    assert leaves_equal(resumed.key, uninterrupted.key)  # the loop's key stream is unchanged
    assert not leaves_equal(resumed.learner.actor_params, uninterrupted.learner.actor_params)


def poison_recomputed_physics(state):
    """Garbage in every MJX data field outside the integration state: NaN, flipped flags,
    out-of-range indices. Whatever reads one of them before recomputing it changes."""

    def poison(path, leaf):
        if path[0].name in CARRIED_PHYSICS:
            return leaf
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            return jnp.full_like(leaf, jnp.nan)
        if leaf.dtype == jnp.bool_:
            return ~leaf
        return jnp.full_like(leaf, 7)

    physics = jax.tree_util.tree_map_with_path(poison, state.env_state.pipeline_state)
    return state.replace(env_state=state.env_state.replace(pipeline_state=physics))


def test_the_next_step_recomputes_all_physics_a_checkpoint_drops(trainer):
    # 6-action episodes: the two iterations of 4 steps run through resets as well.
    state, _ = trainer.run_chunk(trainer.init(seed_key(6)), 2)
    expected, expected_metrics = trainer.run_chunk(state, 2)
    poisoned, poisoned_metrics = trainer.run_chunk(poison_recomputed_physics(state), 2)
    assert leaves_equal(poisoned_metrics, expected_metrics)
    assert leaves_equal(checkpoint_parts(poisoned), checkpoint_parts(expected))
    assert not leaves_equal(poisoned, expected)  # the poison was there: a field no step writes
    kept, envs = checkpoint_parts(state)
    assert leaves_equal(kept.learner, state.learner)
    assert leaves_equal(envs.env_state.obs, state.env_state.obs)
    full = len(gzip.compress(state_to_bytes(state.env_state)))
    assert len(gzip.compress(state_to_bytes(envs))) < full


def test_vmapped_seeds_equal_the_seeds_run_one_by_one(trainer):
    keys = jnp.stack([seed_key(11 + i) for i in range(BATCH)])
    batch, metrics = trainer.run_chunk_batch(trainer.init_batch([trainer.config] * BATCH, keys), 2)
    assert metrics["learner"]["actor_loss"].shape == (BATCH, 2)
    for index, state in enumerate(Trainer.member_states(batch)):
        single, single_metrics = trainer.run_chunk(trainer.init(keys[index]), 2)
        assert_close_trees(state, single, f"seed {index}")
        np.testing.assert_allclose(
            trainer.member_metrics(metrics, index, trainer.config)["learner"]["value_loss"],
            single_metrics["learner"]["value_loss"],
            rtol=1e-4,
        )
    restacked = Trainer.stack_members(Trainer.member_states(batch))
    assert leaves_equal(restacked, batch)


def poison(state, path=("params", "tracking", "kernel")):
    params = state.learner.actor_params
    leaf = params
    for key in path:
        leaf = leaf[key]
    bad = leaf.at[..., 0, 0].set(jnp.nan)
    tracking = {**params["params"]["tracking"], "kernel": bad}
    new_params = {"params": {**params["params"], "tracking": tracking}}
    return state.replace(learner=state.learner.replace(actor_params=new_params))


def test_nan_stops_training_naming_the_iteration_and_quantity(trainer):
    state, _ = trainer.run_chunk(trainer.init(seed_key(6)), 2)
    with pytest.raises(TrainingDivergedError) as raised:
        trainer.run_chunk(poison(state), 2)
    error = raised.value
    assert error.iteration == 2 and error.env_step == 3 * STEPS_PER_ITERATION
    assert "actor_params" in error.quantities and "actor_loss" in error.quantities
    assert "iteration 2" in str(error) and "actor_params" in str(error)
    keys = jnp.stack([seed_key(6 + i) for i in range(BATCH)])
    batch, _ = trainer.run_chunk_batch(trainer.init_batch([trainer.config] * BATCH, keys), 2)
    states = Trainer.member_states(batch)
    states[1] = poison(states[1])
    with pytest.raises(TrainingDivergedError) as raised:
        trainer.run_chunk_batch(Trainer.stack_members(states), 2)
    assert raised.value.seed_index == 1 and raised.value.iteration == 2


def test_curve_points_at_fixed_env_step_cadence_across_chunks(trainer):
    state = trainer.init(seed_key(8))
    chunks = []
    for _ in range(5):
        state, metrics = trainer.run_chunk(state, 2)
        chunks.append(metrics)
    emitted = np.concatenate([m["curve_emit"] for m in chunks])
    # Every 1.5 iterations (tests/tinytrain.py): windows of 2 and 1 iterations in turn, the
    # steps left over after a point carried into the next window, across chunk boundaries.
    np.testing.assert_array_equal(np.flatnonzero(emitted), [1, 2, 4, 5, 7, 8])
    rows = [row for m in chunks for row in trainer.curve_rows(m)]
    steps = sorted({step for step, _, _ in rows})
    assert steps == [n * STEPS_PER_ITERATION for n in (2, 3, 5, 6, 8, 9)]
    # Window contents: iterations 0-1, 2, 3-4, 5, 6-7, 8.
    windows = [(0, 2), (2, 3), (3, 5), (5, 6), (6, 8), (8, 9)]
    episodes = np.concatenate([m["episodes"]["episodes"] for m in chunks])
    successes = np.concatenate([m["episodes"]["success"] for m in chunks])
    losses = np.concatenate([m["learner"]["value_loss"] for m in chunks])
    lam = np.concatenate([m["lambda_c"] for m in chunks])
    std = np.concatenate([m["policy_std"] for m in chunks])
    by_step = {}
    for step, name, value in rows:
        by_step.setdefault(step, {})[name] = value
    for (start, stop), step in zip(windows, steps, strict=True):
        point = by_step[step]
        assert point["episodes_finished"] == episodes[start:stop].sum() > 0
        assert point["success_rate"] == pytest.approx(
            successes[start:stop].sum() / episodes[start:stop].sum()
        )
        assert point["value_loss"] == pytest.approx(losses[start:stop].mean(), rel=1e-5)
        assert point["lambda_c"] == pytest.approx(lam[stop - 1])
        assert point["policy_std"] == pytest.approx(std[stop - 1]) and 0 < std[stop - 1] < 1
    expected = {
        "success_rate",
        "obstacle_crash_rate",
        "boundary_crash_rate",
        "collisions",
        "mean_return",
        "episode_cost",
        "episodes_finished",
        "lambda_c",
        "policy_std",
        "kl",
        "entropy",
        "actor_loss",
        "aux_loss",
        "cost_value_loss",
    }
    assert expected <= set(by_step[steps[0]])


def test_policy_apply_is_the_deterministic_fused_mean(trainer, tmp_path):
    state, _ = trainer.run_chunk(trainer.init(seed_key(9)), 2)
    params = trainer.policy_params(state)
    obs = state.env_state.obs[0]
    action = trainer.policy_apply(params, obs)
    assert action.shape == (2, 4)
    # The algorithm's own policy, jitted as one program (eagerly, each of its ops compiles).
    expected = jax.jit(
        lambda actor, stats, obs: trainer.algorithm.policy(actor, normalize(stats, obs), obs).mean
    )(params.actor_params, state.normalizers.obs, obs)
    np.testing.assert_allclose(np.asarray(action), np.asarray(expected), rtol=1e-6)
    path = save_checkpoint(tmp_path / "policy.ckpt", checkpoint_parts(state)[0])
    loaded = load_checkpoint(path, trainer.checkpoint_templates()[0])
    np.testing.assert_array_equal(
        np.asarray(trainer.policy_apply(trainer.policy_params(loaded), obs)), np.asarray(action)
    )
    from_file = load_policy(path, trainer.config)
    np.testing.assert_array_equal(
        np.asarray(trainer.policy_apply(from_file, obs)), np.asarray(action)
    )


def test_a_policy_file_round_trips_and_refuses_another_configs_structure(trainer, tmp_path):
    state, _ = trainer.run_chunk(trainer.init(seed_key(11)), 2)
    params = trainer.policy_params(state)
    path = save_policy(tmp_path / "run" / "policy.msgpack", params)
    loaded = load_policy_file(path, trainer.config)
    assert leaves_equal(loaded, params)
    obs = state.env_state.obs[0]
    np.testing.assert_array_equal(
        np.asarray(trainer.policy_apply(loaded, obs)),
        np.asarray(trainer.policy_apply(params, obs)),
    )
    whole = save_checkpoint(tmp_path / "whole.ckpt", state)
    assert path.stat().st_size < whole.stat().st_size / 2  # parameters only, no env state
    with pytest.raises(CheckpointError, match="does not match the policy of this mappo run"):
        load_policy_file(path, tiny_config("mappo"))
    config = trainer.config
    wider = dataclasses.replace(
        config, train=dataclasses.replace(config.train, hidden_sizes=(32, 16))
    )
    with pytest.raises(CheckpointError, match="does not match"):
        load_policy_file(path, wider)
    with pytest.raises(CheckpointError, match="does not match"):
        load_policy_file(whole, trainer.config)  # a TrainState is not a policy


def test_checkpoint_is_atomic_and_refuses_mismatches(trainer, tmp_path, monkeypatch):
    state = trainer.init(seed_key(10))
    path = save_checkpoint(tmp_path / "ckpt" / "run.ckpt", state)
    original = path.read_bytes()
    assert leaves_equal(load_checkpoint(path, trainer.state_template()), state)

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, trainer.run_chunk(state, 2)[0])
    monkeypatch.undo()
    assert path.read_bytes() == original
    assert sorted(p.name for p in path.parent.iterdir()) == ["run.ckpt"]

    other = Trainer(tiny_config("mappo"))  # an ablation's state is TASRP's ("Run batches")
    with pytest.raises(CheckpointError, match="does not match"):
        load_checkpoint(path, other.state_template())
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(CheckpointError):
        load_checkpoint(garbage, trainer.state_template())
