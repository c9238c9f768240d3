"""Quadrotor physics through the env's own step path (Eq. 2, MJX semi-implicit Euler).

Every expected value is derived by hand from Table 3: T = lambda_T m g (1 + alpha_T u_T) / 2
along body +z, tau = k_M u in the body frame, I = diag(2.3951e-5, 2.3951e-5, 3.2347e-5).
MuJoCo's Euler integrator is semi-implicit: v_{n+1} = v_n + dt a, x_{n+1} = x_n + dt v_{n+1},
so after the two physics steps of one action from rest v = 2 dt a and x - x_0 = 3 dt^2 a
(the continuous value would be 2 dt^2 a).
"""

import numpy as np
import pytest

import tasrp.env as tenv  # before jax: `import tasrp` sets the CPU XLA flag

# isort: split
import jax
import jax.numpy as jnp

from tasrp.config import ConfigError, make_run_config

ENV = tenv.make_env(scenario="random")
P = ENV.params
HOVER = P.hover_command
STEPS = 50  # 1 s of 50 Hz control
START = np.array([[0.0, 0.0, 1.5], [1.0, 1.0, 1.5]])  # both level, at rest, in free air


@jax.jit
def rollout(actions: jax.Array) -> tuple[jax.Array, jax.Array]:
    """actions [STEPS, 2, 4] from rest at START -> qpos [STEPS, 2, 7], qvel [STEPS, 2, 6]
    after each action, stepped by `PursuitEnv.transition` (the env's step without reset)."""
    state = ENV.reset(jax.random.PRNGKey(0))
    qpos = jnp.concatenate([jnp.asarray(START), jnp.tile(jnp.array([1.0, 0, 0, 0]), (2, 1))], -1)
    pipeline = state.pipeline_state.replace(qpos=qpos.reshape(-1), qvel=jnp.zeros(12))
    state = state.replace(pipeline_state=pipeline, info={**state.info, "uav_pos": START})

    def body(state, action):
        state, _ = ENV.transition(state, action)
        ps = state.pipeline_state
        return state, (ps.qpos.reshape(2, 7), ps.qvel.reshape(2, 6))

    _, (qpos, qvel) = jax.lax.scan(body, state, actions)
    return qpos, qvel


def hover_actions() -> np.ndarray:
    actions = np.zeros((STEPS, 2, 4), np.float32)
    actions[:, :, 0] = HOVER
    return actions


def quat_to_tilt_axis(quat: np.ndarray) -> tuple[float, np.ndarray]:
    """Unit quaternion (w, x, y, z) -> rotation angle, world direction of the body z axis."""
    w, x, y, z = quat
    angle = 2 * np.arccos(np.clip(w, -1, 1))
    body_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    return angle, body_z


def test_hover_command_is_the_weight():
    thrust = P.thrust_to_weight * P.mass * P.gravity * (1 + P.thrust_scale * HOVER) / 2
    np.testing.assert_allclose(thrust, P.mass * P.gravity, rtol=1e-12)
    np.testing.assert_allclose(HOVER, 0.0701754, atol=1e-6)


def test_hover_holds_altitude_for_one_second():
    qpos, qvel = jax.device_get(rollout(hover_actions()))
    drift = np.abs(qpos[:, :, :3] - START[None]).max()
    assert drift < 0.01, drift
    # Nothing tilts or spins without a torque command.
    np.testing.assert_allclose(qpos[:, :, 3], 1.0, atol=1e-6)
    np.testing.assert_allclose(qvel[:, :, 3:], 0.0, atol=1e-6)


def test_minimum_thrust_acceleration_matches_semi_implicit_euler():
    actions = hover_actions()
    actions[0, 0, 0] = -1.0  # UAV 0 at minimum thrust for one action; UAV 1 hovers
    qpos, qvel = jax.device_get(rollout(actions))
    accel = -P.gravity * (1 - 0.2375)  # T_min = lambda_T (1 - alpha_T) / 2 m g = 0.2375 m g
    dt = P.physics_dt
    np.testing.assert_allclose(qvel[0, 0, 2] / P.action_dt, accel, rtol=1e-4)
    np.testing.assert_allclose(qpos[0, 0, 2] - START[0, 2], 3 * dt * dt * accel, rtol=1e-4)
    np.testing.assert_allclose(qvel[0, 0, :2], 0.0, atol=1e-7)
    np.testing.assert_allclose(qvel[0, 1, :3], 0.0, atol=1e-6)
    # Action 1 is hover again: the velocity reached is kept.
    np.testing.assert_allclose(qvel[1, 0, 2], qvel[0, 0, 2], rtol=1e-4)


def test_full_roll_and_yaw_torques_give_k_m_over_inertia():
    actions = hover_actions()
    actions[0, 0, 1] = 1.0  # UAV 0: full roll
    actions[0, 1, 3] = 1.0  # UAV 1: full yaw
    _, qvel = jax.device_get(rollout(actions))
    ixx, _, izz = P.inertia
    roll_accel = qvel[0, 0, 3:] / P.action_dt
    yaw_accel = qvel[0, 1, 3:] / P.action_dt
    np.testing.assert_allclose(roll_accel[0], P.torque_scale / ixx, rtol=1e-4)  # 417.5 rad/s^2
    np.testing.assert_allclose(roll_accel[1:], 0.0, atol=1e-3)
    np.testing.assert_allclose(yaw_accel[2], P.torque_scale / izz, rtol=1e-4)  # 309.2 rad/s^2
    np.testing.assert_allclose(yaw_accel[:2], 0.0, atol=1e-3)


def test_saturating_torques_stop_at_the_body_rate_bound():
    """Full torques held for 1 s. UAV 0, roll and pitch: I_xx = I_yy, so the gyroscopic term
    (I omega) x omega stays 0 and |omega| grows by dt sqrt(2) k_M / I_xx = 5.905 rad/s per
    physics step, 11.81 per action, until the bound of 100 rad/s (PhysX's default
    maxAngularVelocity): first reached in action 9 (8 x 11.81 = 94.5). UAV 1, all three
    axes: the coupling integrated explicitly grew the rates to 2.6e5 rad/s in 40 actions and
    to NaN in 50 without the bound; with it they end at the bound, direction kept."""
    actions = hover_actions()
    actions[:, 0, 1:3] = 1.0
    actions[:, 1, 1:] = 1.0
    qpos, qvel = jax.device_get(rollout(actions))
    assert np.isfinite(qpos).all() and np.isfinite(qvel).all()
    rate = np.linalg.norm(qvel[:, :, 3:], axis=-1)  # [STEPS, 2]
    per_action = P.action_dt * np.sqrt(2) * P.torque_scale / P.inertia[0]
    np.testing.assert_allclose(per_action, 11.8092, rtol=1e-4)
    expected = np.minimum(np.arange(1, STEPS + 1) * per_action, P.max_body_rate)
    np.testing.assert_allclose(rate[:, 0], expected, rtol=1e-4)
    assert np.argmax(rate[:, 0] >= P.max_body_rate * (1 - 1e-6)) == 8  # the 9th action
    np.testing.assert_allclose(qvel[:, 0, 3], qvel[:, 0, 4], rtol=1e-5)  # roll = pitch rate
    np.testing.assert_allclose(qvel[:, 0, 5], 0.0, atol=1e-4)  # float32 rounding only
    assert rate.max() <= P.max_body_rate * (1 + 1e-6), rate.max()
    np.testing.assert_allclose(rate[-10:, 1], P.max_body_rate, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(qpos[:, :, 3:], axis=-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("bound", [0.0, 2e4])
def test_body_rate_bound_is_range_checked(bound):
    with pytest.raises(ConfigError, match="env.max_body_rate"):
        make_run_config("mappo", env={"max_body_rate": bound})


def test_commands_are_clipped_to_the_unit_box():
    big, unit = hover_actions(), hover_actions()
    big[0, 0] = [5.0, 3.0, -7.0, 2.0]
    unit[0, 0] = [1.0, 1.0, -1.0, 1.0]
    for clipped, reference in zip(rollout(big), rollout(unit), strict=True):
        np.testing.assert_array_equal(clipped, reference)


def tilt_then_hover(axis: int, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """One action of full torque on `axis` (1 roll, 2 pitch), one of the opposite torque to stop
    the rotation, then hover thrust: the body keeps a fixed tilt and accelerates sideways."""
    actions = hover_actions()
    actions[0, 0, axis] = sign
    actions[1, 0, axis] = -sign
    return jax.device_get(rollout(actions))


def check_sideways_acceleration(qpos, qvel, direction: np.ndarray) -> None:
    # Stopped rotating after the second action: omega is (k_M / I)(dt + dt - dt - dt) = 0.
    np.testing.assert_allclose(qvel[1:, 0, 3:], 0.0, atol=1e-4)
    angle, body_z = quat_to_tilt_axis(qpos[1, 0, 3:])
    # Hand value: omega 1, 2, 1, 0 x dt alpha per physics step -> 4 dt^2 alpha of tilt.
    np.testing.assert_allclose(angle, 4 * P.physics_dt**2 * P.torque_scale / P.inertia[0], 1e-4)
    np.testing.assert_allclose(body_z[:2] / np.linalg.norm(body_z[:2]), direction, atol=1e-5)
    # With T = m g along the tilted body z, the horizontal acceleration is g sin(angle).
    horizontal = qvel[:, 0, :2] @ direction
    later = horizontal[21] - horizontal[1]
    np.testing.assert_allclose(later / (20 * P.action_dt), P.gravity * np.sin(angle), rtol=1e-3)
    lateral = qvel[:, 0, :2] @ np.array([-direction[1], direction[0]])
    np.testing.assert_allclose(lateral, 0.0, atol=1e-5)
    assert np.all(np.diff(horizontal[1:]) > 0)


def test_positive_pitch_tilts_thrust_towards_plus_x():
    qpos, qvel = tilt_then_hover(axis=2, sign=1.0)
    check_sideways_acceleration(qpos, qvel, np.array([1.0, 0.0]))
    assert qpos[-1, 0, 0] > START[0, 0] + 0.5  # 9.6 deg of tilt for ~1 s: well over 0.5 m


def test_positive_roll_tilts_thrust_towards_minus_y():
    qpos, qvel = tilt_then_hover(axis=1, sign=1.0)
    check_sideways_acceleration(qpos, qvel, np.array([0.0, -1.0]))
    assert qpos[-1, 0, 1] < START[0, 1] - 0.5
