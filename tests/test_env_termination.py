"""Termination, capture, truncation and auto-reset (section 3.4, SPEC §3) on planted states.

A planted state is a reset state whose MJX coordinates, target and obstacle table are
overwritten (the fields `PursuitEnv.transition` reads). Every case is stepped with hover
thrust, which keeps a level UAV at rest to float precision, so the flags after the step
are decided by the planted positions. The env (7-action episodes) comes from envsetup.
"""

import numpy as np
import pytest
from envsetup import BATCH, ENV, SHARED_PROGRAMS, hover, reset_batch, step_batch

from tasrp.env import layout_index as ix  # before jax: `import tasrp` sets the CPU XLA flag
from tasrp.env.observation import PhysicalState, encode_observation, observation_parts

# isort: split
import jax
import jax.numpy as jnp

pytestmark = SHARED_PROGRAMS

P = ENV.params
EPISODE = P.episode_actions
CYLINDER = np.array([1.0, 1.0, 0.3, 2.8, 1.0])  # the one active obstacle of planted scenes
FAR = np.array([-1.0, -1.5, 1.5])  # a free-air spot clear of the cylinder and the boundary
TARGET = np.array([0.0, 2.0, 1.5])
FLAGS = ("crash_obstacle", "crash_boundary", "collision_uav", "captured")
LEVEL = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))


def host_copy(state):
    """A writable NumPy copy of a (batched) State, to plant values into."""
    return jax.tree.map(np.array, jax.device_get(state))


def plant(batch, i: int, uav_pos: np.ndarray, target_pos: np.ndarray = TARGET) -> None:
    """Overwrite env i of a host batch in place: UAVs level at rest at uav_pos [2, 3], the
    target at target_pos and a single active cylinder (CYLINDER) in slot 0."""
    info = batch.info
    batch.pipeline_state.qpos[i] = np.concatenate([uav_pos, LEVEL], -1).reshape(-1)
    batch.pipeline_state.qvel[i] = 0.0
    info["uav_pos"][i] = uav_pos
    info["uav_vel"][i] = 0.0
    info["target_pos"][i] = target_pos
    info["target_waypoint"][i] = target_pos + np.array([0.0, 0.5, 0.0])
    info["obstacles"][i] = 0.0
    info["obstacles"][i, 0] = CYLINDER


# name -> (UAV positions [2, 3], target position, flag expected, episode ends)
CASES = {
    "inside_cylinder": ([[1.1, 1.0, 1.5], FAR], TARGET, "crash_obstacle", True),
    # Crash when the axis distance < r_m + r_U = 0.35 m.
    "touching_cylinder": ([[1.34, 1.0, 1.5], FAR], TARGET, "crash_obstacle", True),
    "clear_of_cylinder": ([[1.36, 1.0, 1.5], FAR], TARGET, None, False),
    "inside_inactive_cylinder": ([[1.1, 1.0, 1.5], FAR], TARGET, None, False),
    "above_cylinder": ([[1.0, 1.0, 2.9], FAR], TARGET, None, False),
    "outside_radius": ([[0.0, -3.02, 1.5], FAR], TARGET, "crash_boundary", True),
    "below_floor": ([[0.0, 0.0, 0.29], FAR], TARGET, "crash_boundary", True),
    "above_ceiling": ([[0.0, 0.0, 3.01], FAR], TARGET, "crash_boundary", True),
    "teammate_too_close": ([FAR, FAR + np.array([0.05, 0.0, 0.0])], TARGET, "collision_uav", True),
    "teammate_just_apart": ([FAR, FAR + np.array([0.0, 0.11, 0.0])], TARGET, None, False),
    "at_the_target": ([[0.0, 1.9, 1.5], FAR], TARGET, "captured", False),
    "free_air": ([[0.0, 0.0, 1.5], FAR], TARGET, None, False),
}


@pytest.fixture(scope="module")
def planted_step():
    """The planted cases in the first envs of a batch (the rest as drawn), one hover step."""
    names = list(CASES)
    before = host_copy(reset_batch(jax.random.split(jax.random.PRNGKey(7), BATCH)))
    for i, name in enumerate(names):
        plant(before, i, np.asarray(CASES[name][0]), np.asarray(CASES[name][1]))
    # Same geometry as inside_cylinder, activation flag xi = 0: no obstacle there.
    before.info["obstacles"][names.index("inside_inactive_cylinder"), 0, 4] = 0.0
    after = step_batch(before, hover())
    return names, before, jax.device_get(after)


@pytest.mark.parametrize("case", list(CASES))
def test_planted_state_raises_exactly_its_flag(planted_step, case):
    names, _, after = planted_step
    i = names.index(case)
    _, _, flag, ends = CASES[case]
    for name in FLAGS:
        assert bool(after.info[name][i]) == (name == flag), name
    failure = flag is not None and flag != "captured"
    assert bool(after.info["failure"][i]) == failure
    assert bool(after.info["truncated"][i]) is False
    assert float(after.done[i]) == float(ends)


def test_failure_ends_the_episode_for_both_uavs(planted_step):
    names, before, after = planted_step
    i = names.index("inside_cylinder")  # only UAV 0 crashed
    # Both UAVs take the crash penalty and the failure cost.
    assert (after.reward[i] < -ENV.params.reward_crash + 1.0).all()
    assert (after.info["cost"][i] >= 1.0).all()
    # The next state is a fresh episode for both: step 0, new layout, new level starts at rest.
    assert int(after.info["step"][i]) == 0
    assert not np.allclose(after.info["obstacles"][i], before.info["obstacles"][i])
    active = after.info["obstacles"][i][:, 4] > 0
    assert active.sum() in (4, 5)
    pos = after.info["uav_pos"][i]
    assert (pos[:, :2] >= -1.5).all() and (pos[:, :2] <= -0.5).all()
    z_low, z_high = P.uav_start_z_range
    assert (pos[:, 2] >= z_low).all() and (pos[:, 2] <= z_high).all()
    qpos = after.pipeline_state.qpos[i].reshape(2, 7)
    np.testing.assert_array_equal(qpos[:, :3], pos)
    np.testing.assert_array_equal(qpos[:, 3:], np.tile([1.0, 0, 0, 0], (2, 1)))
    np.testing.assert_array_equal(after.pipeline_state.qvel[i], 0.0)
    np.testing.assert_array_equal(after.info["acc_return"][i], 0.0)
    assert float(after.info["acc_progress"][i]) == 0.0  # the new episode has been paid none
    assert int(after.info["episode_length"][i]) == 1


def decode_global_state(gs: np.ndarray) -> PhysicalState:
    """Invert `global_state` (Eq. 3 layout; positions / 3 m, velocities / 4 m/s, body rates
    / 10 rad/s, radius / R_env, height / z_max) -> the world state it was built from."""
    pos, vel, rate = P.obs_position_scale / 2, P.obs_velocity_scale, P.obs_angvel_scale
    uav = gs[: 2 * ix.UAV_STATE_SIZE].reshape(2, ix.UAV_STATE_SIZE)
    obstacles = gs[32:].reshape(5, 5) * np.array([pos, pos, P.arena_radius, P.z_max, 1.0])
    return PhysicalState(
        uav_pos=jnp.asarray(uav[:, 0:3] * pos),
        uav_vel=jnp.asarray(uav[:, 3:6] * vel),
        uav_quat=jnp.asarray(uav[:, 6:10]),
        uav_angvel=jnp.asarray(uav[:, 10:13] * rate),
        target_pos=jnp.asarray(gs[26:29] * pos),
        target_vel=jnp.asarray(gs[29:32] * vel),
        obstacles=jnp.asarray(obstacles),
    )


def test_terminal_observation_is_the_pre_reset_one(planted_step):
    names, _, after = planted_step
    i = names.index("inside_cylinder")
    terminal_gs = after.info["terminal_global_state"][i]
    world = decode_global_state(terminal_gs)
    # The finished episode's last positions: the planted ones (hover kept them) and its cylinder.
    np.testing.assert_allclose(world.uav_pos, np.asarray(CASES["inside_cylinder"][0]), atol=1e-5)
    np.testing.assert_allclose(world.obstacles[0], CYLINDER, atol=1e-6)
    expected = jax.jit(lambda w: encode_observation(observation_parts(w, P), P))(world)
    np.testing.assert_allclose(after.info["terminal_obs"][i], expected, atol=1e-5)
    assert not np.allclose(after.info["terminal_obs"][i], after.obs[i])
    np.testing.assert_allclose(after.info["global_state"][i][:3], after.info["uav_pos"][i][0] / 3)
    # A step that does not end the episode keeps terminal_obs equal to obs.
    j = names.index("free_air")
    np.testing.assert_array_equal(after.info["terminal_obs"][j], after.obs[j])


def test_time_limit_truncates_and_statistics_are_kept():
    state = host_copy(reset_batch(jax.random.split(jax.random.PRNGKey(11), BATCH)))
    # Env 0 starts with UAV 0 on the target (captured every step), the others as drawn.
    uav = state.info["uav_pos"][0].copy()
    plant(state, 0, uav, uav[0] + np.array([0.02, 0.0, 0.0]))
    returns, captured = np.zeros((BATCH, 2)), np.zeros(BATCH, int)
    for t in range(1, EPISODE + 1):
        state = step_batch(state, hover())
        info = jax.device_get(state.info)
        returns += np.asarray(state.reward)
        captured += info["captured"]
        assert not info["failure"].any()
        if t < EPISODE:
            assert not state.done.any() and not info["truncated"].any()
            np.testing.assert_array_equal(info["step"], t)
    assert (state.done == 1.0).all()
    assert info["truncated"].all() and not info["failure"].any()
    np.testing.assert_array_equal(info["step"], 0)  # both reset
    np.testing.assert_array_equal(info["episode_length"], EPISODE)
    np.testing.assert_allclose(info["episode_return"], returns, rtol=1e-5, atol=1e-6)
    assert captured[0] == EPISODE  # 0.02 m + 7 actions at <= 1.36 m/s < r_c
    assert bool(info["episode_success"][0]) and int(info["episode_first_capture"][0]) == 1
    assert int(info["episode_captured_steps"][0]) == EPISODE
    np.testing.assert_array_equal(info["episode_success"], captured > 0)
    np.testing.assert_array_equal(info["acc_return"], 0.0)
    assert not info["acc_success"].any()


def test_capture_does_not_end_the_episode(planted_step):
    names, _, after = planted_step
    i = names.index("at_the_target")
    assert bool(after.info["captured"][i]) and float(after.done[i]) == 0.0
    assert int(after.info["step"][i]) == 1
    assert bool(after.info["acc_success"][i]) and int(after.info["acc_first_capture"][i]) == 1
