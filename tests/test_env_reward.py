"""Reward and cost per agent (tasrp.env.reward) against hand-derived values, with the
weights taken from EnvParams (so a grid can set them and they enter the run's hash)."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax.numpy as jnp
import numpy as np
import pytest

from tasrp.config import ConfigError, make_run_config
from tasrp.env.params import EnvParams
from tasrp.env.reward import safety_cost, task_reward

# One active cylinder at the origin, radius 0.3 m, 2.8 m tall; an inactive one far away.
OBSTACLES = jnp.array([[0.0, 0.0, 0.3, 2.8, 1.0], [2.0, 2.0, 0.3, 2.8, 0.0]])
# UAV 0 at 0.5 m from the axis: surface distance 0.5 - 0.3 - 0.05 = 0.15 m (half of the
# 0.3 m threshold); UAV 1 in free air, 1.2 m above the floor, 2 m from its teammate.
UAV_POS = jnp.array([[0.5, 0.0, 1.5], [-1.5, 0.0, 1.5]])


@pytest.mark.parametrize("weight", [1.0, 0.25, 0.0])
def test_shaped_cost_is_the_intrusion_times_the_shaping_weight(weight):
    params = EnvParams(cost_shaping_weight=weight)
    calm = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(False), params)
    np.testing.assert_allclose(calm, [0.5 * weight, 0.0], atol=1e-6)
    crashed = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(True), params)
    np.testing.assert_allclose(crashed, [1.0 + 0.5 * weight, 1.0], atol=1e-6)


def test_cost_thresholds_come_from_the_params():
    wider = EnvParams(cost_obstacle_distance=0.6)  # 0.15 m is now a quarter of the way in
    cost = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(False), wider)
    np.testing.assert_allclose(cost, [0.75, 0.0], atol=1e-6)
    low = jnp.array([[-1.5, 0.0, 0.4], [-1.5, 1.0, 1.5]])  # 0.1 m above z_min = 0.3 m
    np.testing.assert_allclose(
        safety_cost(low, OBSTACLES, jnp.asarray(False), EnvParams()), [0.5, 0.0], atol=1e-6
    )


def test_task_reward_terms_by_hand():
    params = EnvParams(reward_progress=2.0, reward_capture=1.0, reward_crash=3.0)
    before, after = jnp.array([1.0, 0.30]), jnp.array([0.9, 0.20])
    captured = after <= params.capture_radius
    angvel = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    thrust = jnp.full(2, params.hover_command + 0.1)
    reward = task_reward(before, after, captured, jnp.asarray(False), angvel, thrust, params)
    proximity = params.reward_proximity * np.exp(-np.array([0.9, 0.2]) / 0.5)
    expected = 2.0 * np.array([0.1, 0.1]) + proximity + np.array([0.0, 1.0])
    expected -= params.reward_body_rate * np.array([1.0, 0.0]) + params.reward_thrust * 0.01
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-7)
    crashed = task_reward(before, after, captured, jnp.asarray(True), angvel, thrust, params)
    np.testing.assert_allclose(crashed, expected - 3.0, rtol=1e-5, atol=1e-6)


def test_reward_weights_are_part_of_the_run_identity():
    default = make_run_config("tasrp")
    lighter = make_run_config("tasrp", env={"cost_shaping_weight": 0.25})
    assert default.config_hash() != lighter.config_hash()
    assert lighter.env.cost_shaping_weight == 0.25
    with pytest.raises(ConfigError, match="env.cost_shaping_weight"):
        make_run_config("tasrp", env={"cost_shaping_weight": -1.0})
