"""Team reward and per-agent cost (tasrp.env.reward) against hand-derived values, with the
weights taken from EnvParams (so a grid can set them and they enter the run's hash)."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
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


N = EnvParams().episode_actions  # 1000: the shaped term is paid per step at w / N


@pytest.mark.parametrize("weight", [1.0, 0.25, 0.0])
def test_shaped_cost_is_the_intrusion_times_the_shaping_weight_per_episode_step(weight):
    params = EnvParams(cost_shaping_weight=weight)
    calm = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(False), params)
    np.testing.assert_allclose(calm, [0.5 * weight / N, 0.0], atol=1e-7)
    crashed = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(True), params)
    np.testing.assert_allclose(crashed, [1.0 + 0.5 * weight / N, 1.0], atol=1e-7)


def test_cost_thresholds_come_from_the_params():
    wider = EnvParams(cost_obstacle_distance=0.6)  # 0.15 m is now a quarter of the way in
    cost = safety_cost(UAV_POS, OBSTACLES, jnp.asarray(False), wider)
    np.testing.assert_allclose(cost, [0.75 / N, 0.0], atol=1e-7)
    low = jnp.array([[-1.5, 0.0, 0.4], [-1.5, 1.0, 1.5]])  # 0.1 m above z_min = 0.3 m
    np.testing.assert_allclose(
        safety_cost(low, OBSTACLES, jnp.asarray(False), EnvParams()), [0.5 / N, 0.0], atol=1e-7
    )


# Planted constant states: (positions [2, 3], each UAV's shaped intrusion).
HELD = [
    (UAV_POS, [0.5, 0.0]),  # UAV 0 halfway into the obstacle threshold, UAV 1 in free air
    ([[-1.5, 0.0, 1.5], [-1.5, 0.12, 1.5]], [0.4, 0.4]),  # 0.12 m apart, d_min = 0.2 m
]


@pytest.mark.parametrize(("weight", "actions"), [(1.0, 1000), (0.25, 1000), (1.0, 200)])
@pytest.mark.parametrize("failed", [False, True])
@pytest.mark.parametrize(("positions", "intrusion"), HELD)
def test_episode_cost_sum_is_failure_plus_weight_times_intrusion(
    weight, actions, failed, positions, intrusion
):
    # A full-length episode held at a constant intrusion; a failure, if any, on the last step.
    params = EnvParams(cost_shaping_weight=weight, episode_actions=actions)
    failure = jnp.zeros(actions, bool).at[-1].set(failed)
    pos = jnp.asarray(positions)
    per_step = jax.vmap(lambda f: safety_cost(pos, OBSTACLES, f, params))(failure)
    expected = float(failed) + weight * np.asarray(intrusion)
    np.testing.assert_allclose(per_step.sum(0), expected, rtol=1e-4, atol=1e-6)


def test_teammate_intrusion_enters_the_cost_of_both():
    params = EnvParams()
    free = jnp.array([[-1.5, 0.0, 1.5], [-1.5, 0.15, 1.5]])  # 0.15 m apart: intrusion 0.25
    np.testing.assert_allclose(
        safety_cost(free, OBSTACLES, jnp.asarray(False), params), [0.25 / N] * 2, rtol=1e-5
    )


HOVER = EnvParams().hover_command
STILL = jnp.zeros((2, 3))  # body rates


def reward(before, after, gap=1.0, failure=False, angvel=STILL, thrust=(HOVER, HOVER),
           progress_so_far=0.0, **weights):  # fmt: skip
    params = EnvParams(**weights)
    return np.asarray(
        task_reward(
            jnp.asarray(before, jnp.float32),
            jnp.asarray(after, jnp.float32),
            jnp.asarray(gap, jnp.float32),
            jnp.asarray(failure),
            jnp.asarray(angvel, jnp.float32),
            jnp.asarray(thrust, jnp.float32),
            params,
            jnp.asarray(progress_so_far, jnp.float32),
        )
    )


def test_task_reward_team_terms_by_hand():
    p = EnvParams(reward_progress=2.0, reward_capture=1.0, reward_crash=3.0)
    # The nearest pursuer closes from 0.30 to 0.20 m (within r_c = 0.25); the other one
    # closes from 1.0 to 0.9 m, which the team terms do not see.
    angvel = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    thrust = (HOVER + 0.1, HOVER)
    got = reward([1.0, 0.30], [0.9, 0.20], angvel=angvel, thrust=thrust,
                 reward_progress=2.0, reward_capture=1.0, reward_crash=3.0)  # fmt: skip
    team = 2.0 * 0.1 + p.reward_proximity * np.exp(-0.2 / 0.5) + 1.0
    own = np.array([p.reward_body_rate * 1.0 + p.reward_thrust * 0.01, 0.0])
    np.testing.assert_allclose(got, team - own, rtol=1e-5, atol=1e-7)
    crashed = reward([1.0, 0.30], [0.9, 0.20], failure=True, angvel=angvel, thrust=thrust,
                     reward_progress=2.0, reward_capture=1.0, reward_crash=3.0)  # fmt: skip
    np.testing.assert_allclose(crashed, team - own - 3.0, rtol=1e-5, atol=1e-6)


def test_a_failure_forfeits_the_progress_the_episode_was_paid():
    # The team closed 2.0 m earlier (10.0 paid at 5 per m) and 0.1 m on this step, then crashes.
    p = EnvParams()
    kept = reward([1.0, 1.5], [0.9, 1.5], failure=True, progress_so_far=10.0)
    forfeited = reward([1.0, 1.5], [0.9, 1.5], failure=True, progress_so_far=10.0,
                       failure_forfeits_progress=True)  # fmt: skip
    # Kept: this step's 0.5 is paid; forfeited: the 10.0 paid earlier is taken back instead.
    np.testing.assert_allclose(kept - forfeited, [p.reward_progress * 0.1 + 10.0] * 2, rtol=1e-5)
    # Without a failure the switch changes nothing, and the default keeps the progress.
    np.testing.assert_allclose(
        reward([1.0, 1.5], [0.9, 1.5], progress_so_far=10.0, failure_forfeits_progress=True),
        reward([1.0, 1.5], [0.9, 1.5], progress_so_far=10.0),
    )
    assert not EnvParams().failure_forfeits_progress


def test_the_env_hands_the_reward_the_progress_its_episode_was_paid():
    # Scripted dashes in the real env with the switch on: on every step, the reward equals
    # task_reward evaluated by hand on the step's positions with the progress summed since
    # the episode's start (from the positions too), so a failure step takes back exactly that.
    from tasrp.env import PursuitEnv
    from tasrp.env.reward import teammate_distance

    params = EnvParams(failure_forfeits_progress=True, episode_actions=200)
    pursuit = PursuitEnv(params)
    state = jax.jit(jax.vmap(pursuit.reset))(jax.random.split(jax.random.PRNGKey(3), 4))
    dash = jnp.array([[1.0, 0.0, 0.3, 0.0]] * 2)  # full thrust, pitched: it leaves fast
    step = jax.jit(jax.vmap(lambda s: pursuit.transition(s, dash)[0]))

    @jax.jit
    @jax.vmap
    def by_hand(before, after, paid):
        """task_reward on one env's step from its positions, and the progress it pays."""
        d0 = jnp.linalg.norm(before["target_pos"][None] - before["uav_pos"], axis=-1)
        d1 = jnp.linalg.norm(after["target_pos"][None] - after["uav_pos"], axis=-1)
        expected = task_reward(d0, d1, teammate_distance(after["uav_pos"]), after["failure"],
                               after["uav_angvel"], dash[:, 0], params, paid)
        return expected, params.reward_progress * (d0.min() - d1.min())

    paid = np.zeros(4, np.float32)  # progress summed from the positions, per env
    live = np.ones(4, bool)
    failures = 0
    for _ in range(200):
        before = state.info
        state = step(state)
        expected, progress = by_hand(before, state.info, jnp.asarray(paid))
        np.testing.assert_allclose(np.asarray(state.reward)[live], np.asarray(expected)[live],
                                   rtol=1e-4, atol=1e-5)
        paid = np.where(live, paid + np.asarray(progress), paid)
        failures += int(np.asarray(state.info["failure"])[live].sum())
        live &= ~np.asarray(state.done > 0)
        if not live.any():
            break
    assert failures == 4  # every dash ended in a failure


def test_one_capture_pays_both_uavs():
    # UAV 0 within r_c, UAV 1 2 m away: both get the capture bonus and the same task reward.
    p = EnvParams()
    got = reward([0.22, 2.0], [0.2, 2.0])
    team = p.reward_progress * 0.02 + p.reward_proximity * np.exp(-0.2 / 0.5) + p.reward_capture
    np.testing.assert_allclose(got, [team, team], rtol=1e-5)
    far = reward([0.32, 2.0], [0.3, 2.0])  # just outside r_c
    nearer = p.reward_proximity * (np.exp(-0.2 / 0.5) - np.exp(-0.3 / 0.5))
    np.testing.assert_allclose(got - far, [p.reward_capture + nearer] * 2, rtol=1e-5)


def test_a_second_uav_on_the_target_earns_nothing_more():
    # Both within r_c (0.2 and 0.22 m) against one (0.2 m, the other 2 m away), 0.5 m apart
    # either way: the same reward for each agent, so stacking is not paid.
    stacked = reward([0.25, 0.3], [0.2, 0.22], gap=0.5)
    one = reward([0.25, 2.0], [0.2, 2.0], gap=0.5)
    np.testing.assert_allclose(stacked, one, rtol=1e-6)
    # Closing in with the second UAV earns nothing either.
    np.testing.assert_allclose(reward([0.2, 1.0], [0.2, 0.3]), reward([0.2, 1.0], [0.2, 1.0]))


@pytest.mark.parametrize("gap", [0.05, 0.1, 0.15, 0.199])
def test_separation_below_d_min_is_penalised_for_both(gap):
    p = EnvParams()
    clear = reward([1.0, 1.5], [1.0, 1.5], gap=0.5)
    close = reward([1.0, 1.5], [1.0, 1.5], gap=gap)
    penalty = p.reward_separation * (1.0 - gap / p.teammate_safe_distance)
    assert penalty > 0
    np.testing.assert_allclose(clear - close, [penalty, penalty], rtol=1e-4, atol=1e-7)
    heavier = reward([1.0, 1.5], [1.0, 1.5], gap=gap, reward_separation=2.0)
    np.testing.assert_allclose(clear - heavier, [2.0 * (1.0 - gap / 0.2)] * 2, rtol=1e-4)


@pytest.mark.parametrize("gap", [0.2, 0.25, 1.0, 3.0])
def test_no_separation_penalty_at_or_beyond_d_min(gap):
    np.testing.assert_allclose(
        reward([1.0, 1.5], [1.0, 1.5], gap=gap), reward([1.0, 1.5], [1.0, 1.5], gap=5.0)
    )


def test_reward_weights_are_part_of_the_run_identity():
    default = make_run_config("tasrp")
    lighter = make_run_config("tasrp", env={"cost_shaping_weight": 0.25})
    assert default.config_hash() != lighter.config_hash()
    assert lighter.env.cost_shaping_weight == 0.25
    apart = make_run_config("tasrp", env={"reward_separation": 1.0})
    assert apart.config_hash() != default.config_hash()
    with pytest.raises(ConfigError, match="env.cost_shaping_weight"):
        make_run_config("tasrp", env={"cost_shaping_weight": -1.0})
    # w = N = 1000 pays the shaped intrusion in full each step (the scale before issue 30).
    full = make_run_config("tasrp", env={"cost_shaping_weight": 1000.0})
    assert full.env.cost_shaping_weight == 1000.0
    with pytest.raises(ConfigError, match="env.cost_shaping_weight"):
        make_run_config("tasrp", env={"cost_shaping_weight": 1000.5})


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("reward_progress", -1.0),
        ("reward_proximity", -0.1),
        ("reward_proximity_length", 0.0),
        ("reward_capture", -0.2),
        ("reward_separation", -0.5),
        ("reward_separation", 1e3),
        ("reward_crash", -5.0),
        ("reward_body_rate", -1e-4),
        ("reward_thrust", 1e3),
    ],
)
def test_reward_weights_are_range_checked(key, value):
    with pytest.raises(ConfigError, match=f"env.{key}"):
        make_run_config("mappo", env={key: value})


def test_mean_progress_pays_each_uavs_own_approach_to_both():
    # The nearer pursuer holds at 0.30 m; the other closes from 1.0 to 0.8 m.
    nearest = reward([1.0, 0.30], [0.8, 0.30])
    mean = reward([1.0, 0.30], [0.8, 0.30], team_progress_measure="mean")
    # "nearest" does not see the farther UAV's approach; "mean" pays both 5.0 x 0.2 / 2.
    np.testing.assert_allclose(mean - nearest, [0.5, 0.5], rtol=1e-5)
    # Both closing 0.1 m: the two measures agree.
    np.testing.assert_allclose(
        reward([1.0, 0.30], [0.9, 0.20], team_progress_measure="mean"),
        reward([1.0, 0.30], [0.9, 0.20]),
        rtol=1e-5,
    )
    # Proximity and capture stay the nearer pursuer's: the farther UAV's arrival adds nothing.
    # UAV 0 holds inside r_c at 0.10 m; UAV 1 arrives from 0.30 to 0.20 m: only its progress pays.
    far_arrives = reward([0.10, 0.30], [0.10, 0.20], team_progress_measure="mean")
    far_stays = reward([0.10, 0.30], [0.10, 0.30], team_progress_measure="mean")
    np.testing.assert_allclose(far_arrives - far_stays, [0.25, 0.25], rtol=1e-4)


def test_team_progress_measure_is_checked_and_in_the_hash_only_when_set():
    default = make_run_config("tasrp")
    assert "team_progress_measure" not in default.canonical_json()  # recorded hashes kept
    mean = make_run_config("tasrp", env={"team_progress_measure": "mean"})
    assert mean.config_hash() != default.config_hash()
    assert make_run_config("tasrp", env={"team_progress_measure": "nearest"}) == default
    with pytest.raises(ConfigError, match="env.team_progress_measure"):
        make_run_config("tasrp", env={"team_progress_measure": "nearer"})
