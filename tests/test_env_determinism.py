"""Determinism, auto-reset and the batched env's compacted reset (SPEC §3).

Rollouts of 64 envs for 30 actions with the shared env of envsetup (7-action episodes, low
starts). A quarter of the envs command minimum thrust and crash into the floor after a
spread of steps, the others take uniform random actions, so episodes end by failure and by
truncation at many different steps, some steps with one finished env, some with a few and
some with most of the batch.
"""

import numpy as np
import pytest
from envsetup import BATCH, ENV, SHARED_PROGRAMS, reset_batch, step_batch

from tasrp.env.batched import BatchedPursuitEnv  # before jax: `import tasrp` sets the flag

# isort: split
import jax

pytestmark = SHARED_PROGRAMS

STEPS = 30
RESET_SLOTS = 3  # steps with 1-3 finished envs take one reset round, more take several
BATCHED = BatchedPursuitEnv(ENV, BATCH, reset_slots=RESET_SLOTS)
batched_step = jax.jit(BATCHED.step)


def actions(key: jax.Array, t: int) -> jax.Array:
    """[BATCH, 2, 4]: uniform in [-1, 1], minimum thrust for the first quarter of the envs."""
    a = jax.random.uniform(jax.random.fold_in(key, t), (BATCH, 2, 4), minval=-1.0, maxval=1.0)
    return a.at[: BATCH // 4, :, 0].set(-1.0)


def rollout(step, key: jax.Array) -> list:
    """The reset state and the STEPS states after it, on the host."""
    k_reset, k_act = jax.random.split(key)
    state = reset_batch(jax.random.split(k_reset, BATCH))
    states = [jax.device_get(state)]
    for t in range(STEPS):
        state = step(state, actions(k_act, t))
        states.append(jax.device_get(state))
    return states


def assert_same(a, b) -> None:
    paths_a, tree_a = jax.tree_util.tree_flatten_with_path(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    assert tree_a == tree_b
    for (path, x), y in zip(paths_a, leaves_b, strict=True):
        np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))


@pytest.fixture(scope="module")
def vmapped() -> list:
    return rollout(step_batch, jax.random.PRNGKey(42))


@pytest.fixture(scope="module")
def compacted() -> list:
    return rollout(batched_step, jax.random.PRNGKey(42))


def test_one_key_gives_identical_trajectories(vmapped):
    again = rollout(step_batch, jax.random.PRNGKey(42))
    for t in range(STEPS + 1):
        assert_same(vmapped[t], again[t])
    other = rollout(step_batch, jax.random.PRNGKey(43))
    assert not np.array_equal(other[-1].info["uav_pos"], vmapped[-1].info["uav_pos"])


def test_rollout_ends_episodes_every_way(vmapped):
    done = np.stack([s.done for s in vmapped[1:]]) > 0  # [T, B]
    failure = np.stack([s.info["failure"] for s in vmapped[1:]])
    truncated = np.stack([s.info["truncated"] for s in vmapped[1:]])
    np.testing.assert_array_equal(done, failure | truncated)
    assert not (failure & truncated).any()
    assert failure.sum() > 0 and truncated.sum() > 0
    per_step = done.sum(1)
    assert (per_step == 1).any()  # one round, one slot used
    assert ((per_step > 1) & (per_step <= RESET_SLOTS)).any()  # one round, several slots
    assert (per_step > RESET_SLOTS).any()  # several rounds


def test_batched_step_matches_vmapped_step_exactly(vmapped, compacted):
    for t in range(STEPS + 1):
        assert_same(compacted[t], vmapped[t])


def test_capped_step_resets_only_the_first_round(vmapped):
    """`max_rounds=1` (the benchmark's `step_one_round`): the first `reset_slots` done envs,
    in index order, get their fresh episodes; later done envs keep their final state."""
    k_act = jax.random.split(jax.random.PRNGKey(42))[1]
    capped_step = jax.jit(lambda s, a: BATCHED.step(s, a, max_rounds=1))
    t = next(t for t in range(STEPS) if (vmapped[t + 1].done > 0).sum() > RESET_SLOTS)
    capped = jax.device_get(capped_step(vmapped[t], actions(k_act, t)))
    done = np.flatnonzero(vmapped[t + 1].done > 0)
    first, later = done[:RESET_SLOTS], done[RESET_SLOTS:]
    np.testing.assert_array_equal(capped.done, vmapped[t + 1].done)
    for b in first:
        np.testing.assert_array_equal(capped.info["uav_pos"][b], vmapped[t + 1].info["uav_pos"][b])
        assert capped.info["step"][b] == 0
    for b in later:
        assert capped.info["step"][b] == vmapped[t].info["step"][b] + 1
        assert not np.array_equal(capped.info["obstacles"][b], vmapped[t + 1].info["obstacles"][b])


def test_auto_reset_draws_a_new_episode(vmapped):
    resets = 0
    for before, after in zip(vmapped[:-1], vmapped[1:], strict=True):
        for b in np.flatnonzero(after.done > 0):
            resets += 1
            assert after.info["step"][b] == 0
            assert after.info["episode_length"][b] == before.info["step"][b] + 1
            assert not np.array_equal(after.info["obstacles"][b], before.info["obstacles"][b])
            assert not np.array_equal(after.info["uav_pos"][b], before.info["uav_pos"][b])
            assert not np.array_equal(after.info["target_pos"][b], before.info["target_pos"][b])
            np.testing.assert_array_equal(after.pipeline_state.qvel[b], 0.0)
            np.testing.assert_array_equal(
                after.pipeline_state.qpos[b].reshape(2, 7)[:, :3], after.info["uav_pos"][b]
            )
        for b in np.flatnonzero(after.done == 0):
            assert after.info["step"][b] == before.info["step"][b] + 1
            np.testing.assert_array_equal(after.info["obstacles"][b], before.info["obstacles"][b])
    assert resets > BATCH  # every env finished at least once, most several times


def test_rewards_costs_observations_finite_and_bounded(vmapped):
    for state in vmapped:
        assert np.isfinite(state.reward).all() and np.isfinite(state.info["cost"]).all()
        assert np.isfinite(state.obs).all() and np.abs(state.obs).max() <= 1.0
        assert np.isfinite(state.info["global_state"]).all()
        assert (state.info["cost"] >= 0).all() and (state.info["cost"] < 2).all()
    failure = np.stack([s.info["failure"] for s in vmapped[1:]])
    cost = np.stack([s.info["cost"] for s in vmapped[1:]])  # [T, B, 2]
    assert (cost[failure] >= 1).all() and (cost[~failure] < 1).all()


def test_reset_and_step_states_have_the_same_types():
    """Same dtypes and weak types, so a jitted step traces once whether it is fed a reset
    state or a stepped one (a weak-typed `done` from reset used to force a second compile)."""
    fresh = reset_batch(jax.random.split(jax.random.PRNGKey(0), BATCH))
    types = lambda s: [jax.typeof(x) for x in jax.tree.leaves(s)]  # noqa: E731
    assert types(fresh) == types(step_batch(fresh, actions(jax.random.PRNGKey(1), 0)))
    assert types(fresh) == types(batched_step(fresh, actions(jax.random.PRNGKey(1), 0)))
