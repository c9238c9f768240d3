"""TASRP (sections 4.2-4.5) on hand-built observations: risk and fusion at planted distances,
the residual's subspace, the teacher's choices, Eq. 38, the Lagrange step and the ablations."""

import functools
import math

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planted_episodes import planted_episodes

from tasrp.algos import build_algorithm, observation_geometry
from tasrp.algos.base import Batch
from tasrp.algos.distributions import log_prob, sample
from tasrp.algos.networks import MLP, POLICY_GAIN, actor_input, dense
from tasrp.algos.tasrp import (
    TasrpActor,
    fused_mean,
    tasrp_actor_loss,
    tasrp_metric_names,
    tasrp_switches,
)
from tasrp.config import ConfigError, make_run_config
from tasrp.env import layout_index as idx
from tasrp.env.params import EnvParams

# The updates compiled once per process (functools.cache below) are shared by tests
# of several names: on one pytest-xdist worker, not compiled on both (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("test_tasrp_algorithm")

ENV = EnvParams()
DELTA_MAX = 0.22
TEACHER_INFLUENCE = 1.6
ABLATIONS = (
    "tasrp-no-teacher",
    "tasrp-no-gate",
    "tasrp-no-residual",
    "tasrp-no-cost",
    "tasrp-no-gate-no-cost",
)


def scene(
    obstacles=(),
    target=(3.0, 0.0, 0.0),
    altitude=1.5,
    margin=1.0,
    inactive=(),
    height=2.8,
):
    """A level UAV's observation [55]: obstacles as (dx, dy, radius) body-frame metres to the
    axis point; `inactive` obstacles are written with flag 0."""
    obs = np.zeros(idx.OBS_SIZE, np.float32)
    obs[idx.SELF_GRAVITY] = (0.0, 0.0, -1.0)
    obs[idx.TARGET_POS] = np.asarray(target) / ENV.obs_position_scale
    slots = [(o, 1.0) for o in obstacles] + [(o, 0.0) for o in inactive]
    for k, ((dx, dy, radius), flag) in enumerate(slots):
        base = idx.OBSTACLES.start + k * idx.OBSTACLE_FEATURES
        obs[base : base + 3] = np.asarray((dx, dy, 0.0)) / ENV.obs_position_scale
        obs[base + 3] = radius / ENV.arena_radius
        obs[base + 4] = height / ENV.z_max
        obs[base + 5] = flag
    obs[idx.CENTER_POS] = np.asarray((0.0, 0.0, ENV.arena_center[2] - altitude)) / 6.0
    obs[idx.BOUNDARY_MARGIN] = margin / ENV.obs_margin_scale
    return obs


def axis_distance(surface: float, radius: float) -> float:
    return surface + radius + ENV.uav_radius


def risk(obs) -> float:
    cfg = make_run_config("tasrp").tasrp
    return float(observation_geometry.explicit_risk(jnp.asarray(obs), ENV, cfg))


def teacher(obs) -> np.ndarray:
    cfg = make_run_config("tasrp").tasrp
    return np.asarray(observation_geometry.teacher_residual(jnp.asarray(obs), ENV, cfg))


def test_decoded_geometry_is_in_metres():
    obs = scene([(1.2, -0.4, 0.3)], target=(2.0, 1.0, -0.5), altitude=1.2, margin=0.9)
    geo = observation_geometry.decode_geometry(jnp.asarray(obs), ENV)
    np.testing.assert_allclose(np.asarray(geo.obstacle_rel[0]), (1.2, -0.4, 0.0), atol=1e-6)
    np.testing.assert_allclose(float(geo.obstacle_radius[0]), 0.3, rtol=1e-6)
    assert bool(geo.obstacle_relevant[0]) and not bool(geo.obstacle_relevant[1])
    np.testing.assert_allclose(np.asarray(geo.target_rel), (2.0, 1.0, -0.5), atol=1e-6)
    np.testing.assert_allclose(float(geo.boundary_margin), 0.9, rtol=1e-6)


def test_risk_at_planted_obstacle_and_boundary_distances():
    # Obstacle surface 0.7 m with influence 1.4 m: r_obs = 0.5, r = 0.5 ** 1.4.
    half = 0.5**1.4
    assert risk(scene([(axis_distance(0.7, 0.3), 0.0, 0.3)])) == pytest.approx(half, rel=1e-5)
    # Boundary margin 0.175 m with influence 0.35 m: r_bnd = 0.5.
    assert risk(scene(margin=0.175)) == pytest.approx(half, rel=1e-5)
    # The larger of the two wins: surface 0.35 m (r_obs = 0.75) beside margin 0.175.
    both = scene([(0.0, axis_distance(0.35, 0.25), 0.25)], margin=0.175)
    assert risk(both) == pytest.approx(0.75**1.4, rel=1e-5)
    # Out of range, inactive, or overflown obstacles carry no risk.
    assert risk(scene([(axis_distance(1.5, 0.3), 0.0, 0.3)])) == 0.0
    assert risk(scene(inactive=[(axis_distance(0.1, 0.3), 0.0, 0.3)])) == 0.0
    assert risk(scene([(axis_distance(0.1, 0.3), 0.0, 0.3)], altitude=2.85)) == 0.0
    assert risk(scene([(axis_distance(0.1, 0.3), 0.0, 0.3)], altitude=2.75)) > 0.8
    # At contact the risk is 1.
    assert risk(scene([(axis_distance(0.0, 0.3), 0.0, 0.3)])) == pytest.approx(1.0)


def test_fusion_weight_and_fused_mean():
    tracking = jnp.asarray([[0.1, 0.2, -0.3, 0.4]])
    residual = jnp.asarray([[0.2, -0.1]])
    gate, planted_risk = jnp.asarray([0.8]), jnp.asarray([0.5])
    mean, alpha = fused_mean(tracking, residual, gate, planted_risk, alpha_max=1.0)
    assert float(alpha[0]) == pytest.approx(0.4)
    np.testing.assert_allclose(np.asarray(mean[0]), [0.1, 0.2 + 0.08, -0.3 - 0.04, 0.4], rtol=1e-6)
    _, alpha_half = fused_mean(tracking, residual, gate, planted_risk, alpha_max=0.5)
    assert float(alpha_half[0]) == pytest.approx(0.2)


def loud_params(algorithm, obs_size=idx.OBS_SIZE, seed=0):
    """Actor params whose output heads are scaled up from their 0.01 initial gain, so that
    residual, gate and tracking outputs are of order one."""
    learner = algorithm.init(jax.random.PRNGKey(seed), obs_size, idx.GLOBAL_STATE_SIZE + 2)
    params = learner.actor_params["params"]
    heads = {
        name: jax.tree_util.tree_map(lambda x: x * 60.0, params[name])
        for name in ("tracking", "safety", "gate")
        if name in params
    }
    return {"params": {**params, **heads}}


def small_config(name):
    return make_run_config(name, train={"hidden_sizes": [16, 16]})


def with_id(obs):
    """The actor's input under the default `train.actor_agent_id`: `[..., A, O + A]`."""
    return actor_input(obs, make_run_config("tasrp").train.actor_agent_id)


def scenes_batch():
    """[5, 2, 55]: five scenes for agent 0 and 1 at different risks."""
    rows = [
        scene([(axis_distance(0.3, 0.3), 0.2, 0.3)]),
        scene([(1.0, 0.15, 0.25)]),
        scene(margin=0.1),
        scene(),
        scene([(0.6, -0.5, 0.3)], margin=0.3),
    ]
    obs = np.stack(rows)
    return jnp.asarray(np.stack([obs, obs[::-1]], axis=1))


def test_policy_residual_moves_only_roll_and_pitch_by_alpha():
    algorithm = build_algorithm(small_config("tasrp"))
    params = loud_params(algorithm)
    obs = scenes_batch()
    out = algorithm.policy(params, obs, obs)
    heads = TasrpActor((16, 16), -0.7, DELTA_MAX, -20.0, -0.1).apply(params, with_id(obs))
    mean, tracking = np.asarray(out.mean), np.asarray(heads.tracking)
    np.testing.assert_array_equal(mean[..., 0], tracking[..., 0])  # thrust untouched
    np.testing.assert_array_equal(mean[..., 3], tracking[..., 3])  # yaw untouched
    alpha = np.asarray(heads.gate) * np.asarray(
        observation_geometry.explicit_risk(obs, ENV, small_config("tasrp").tasrp)
    )
    np.testing.assert_allclose(np.asarray(out.extras["alpha"]), alpha, rtol=1e-6)
    residual = np.asarray(heads.residual)
    np.testing.assert_allclose(
        mean[..., 1:3] - tracking[..., 1:3], alpha[..., None] * residual, atol=1e-6
    )
    assert np.abs(residual).max() <= DELTA_MAX + 1e-7
    assert np.abs(mean[..., 1:3] - tracking[..., 1:3]).max() > 1e-3
    # Zero risk (the empty scene, row 3): the mean is the tracking action.
    np.testing.assert_array_equal(mean[3, 0], tracking[3, 0])


def test_teacher_follows_the_principal_blocking_obstacle_and_target_side_tangent():
    # P straight ahead at 1.2 m (q = s * b = 0.4375 * 1), Q nearer but off-axis
    # (surface 0.56, s = 0.65, b = 0.5 / 0.86 = 0.58: q = 0.378), R close behind (b = 0).
    target = (3.0, 0.3, 0.0)
    p_only = scene([(1.2, 0.0, 0.25)], target=target)
    crowded = scene([(0.5, 0.7, 0.25), (1.2, 0.0, 0.25), (-0.5, 0.0, 0.25)], target=target)
    np.testing.assert_allclose(teacher(crowded), teacher(p_only), atol=1e-6)
    # Hand value: surface 0.9 -> s = 0.4375; normal n = (-1, 0); g = (0.995, 0.0995) prefers
    # t = (0, 1) (towards the target's side); lateral = 0.22 (s t + s^2 n), |.| < 0.22.
    s = (TEACHER_INFLUENCE - 0.9) / TEACHER_INFLUENCE
    lateral = DELTA_MAX * np.asarray([-(s**2), s])
    np.testing.assert_allclose(teacher(p_only), [-lateral[1], lateral[0]], rtol=1e-4)
    # Target on the other side: the tangent flips (roll changes sign, pitch unchanged).
    mirrored = teacher(scene([(1.2, 0.0, 0.25)], target=(3.0, -0.3, 0.0)))
    np.testing.assert_allclose(mirrored, [lateral[1], lateral[0]], rtol=1e-4)


def test_teacher_passes_on_the_free_side_and_is_bounded():
    # Obstacle slightly left of the line to the target: pass right (-y), i.e. roll > 0.
    left = teacher(scene([(1.0, 0.15, 0.25)]))
    right = teacher(scene([(1.0, -0.15, 0.25)]))
    assert left[0] > 0 > right[0]
    np.testing.assert_allclose(left, [-right[0], right[1]], rtol=1e-5)
    # Very close: the composite is clipped to |delta_tea| = 0.22.
    close = teacher(scene([(axis_distance(0.01, 0.3), 0.05, 0.3)]))
    assert np.linalg.norm(close) == pytest.approx(DELTA_MAX, rel=1e-5)
    # Nothing blocking and far from the boundary: no correction.
    np.testing.assert_array_equal(teacher(scene([(-1.0, 0.0, 0.25)])), [0.0, 0.0])


def test_blocking_improvement_reward_eq38():
    algorithm = build_algorithm(small_config("tasrp"))
    # B_t: obstacle dead ahead, surface 0.65 -> s = 0.59375, b = 1. B_t+1: same surface
    # distance, direction (0.8, 0.6) -> b = 0.8. Target distance 3.0 -> 2.9.
    now = scene([(1.0, 0.0, 0.3)], target=(3.0, 0.0, 0.0))
    nxt = scene([(0.8, 0.6, 0.3)], target=(2.9, 0.0, 0.0))
    b_now = (1.6 - 0.65) / 1.6
    expected = 0.35 * (b_now - 0.8 * b_now) + 0.20 * 0.1
    got = algorithm.reward_bonus(jnp.asarray(now), jnp.asarray(nxt))
    assert float(got) == pytest.approx(expected, rel=1e-4)
    # Below the blocking threshold (nothing ahead) the reward is zero, progress or not.
    clear = scene([(-1.0, 0.0, 0.3)], target=(3.0, 0.0, 0.0))
    assert float(algorithm.reward_bonus(jnp.asarray(clear), jnp.asarray(nxt))) == 0.0


def synthetic_batch(
    algorithm, actor_params, key, steps=4, envs=6, cost_return=2.25, episode_costs=()
):
    """A [T, B, A, ...] batch with behaviour data from `actor_params` on hand-built scenes and
    finished episodes of team costs `episode_costs`."""
    keys = jax.random.split(key, 4)
    obs = jnp.tile(scenes_batch()[None, :envs], (steps, 2, 1, 1))[:, :envs]
    out = algorithm.policy(actor_params, obs, obs)
    action = sample(keys[0], out.mean, out.log_std)
    shape = obs.shape[:-1]
    return Batch(
        obs=obs,
        obs_norm=obs,
        critic_input=jax.random.normal(keys[1], (*shape, idx.GLOBAL_STATE_SIZE + 2)),
        action=action,
        log_prob=log_prob(out.mean, out.log_std, action),
        mean=out.mean,
        log_std=out.log_std,
        reward_advantage=jax.random.normal(keys[2], shape),
        reward_target=jax.random.normal(keys[3], shape),
        reward_return=jnp.zeros(shape),
        cost_advantage=jax.random.normal(keys[2], shape) * 0.5 + 0.1,
        cost_target=jnp.zeros(shape),
        cost_return=jnp.full(shape, cost_return),
        **planted_episodes(steps, envs, episode_costs)._asdict(),
    )


@functools.cache
def update_algorithm(name):
    """(algorithm, jitted update) at the update-test sizes, compiled once per name."""
    algorithm = build_algorithm(update_config(name))
    return algorithm, jax.jit(algorithm.update)


def update_config(name, **train_overrides):
    """The update-test sizes (4 steps x 6 envs, 2 epochs of 2 minibatches), then
    `train_overrides`."""
    train = {
        "hidden_sizes": [16, 16],
        "num_envs": 6,
        "rollout_length": 4,
        "num_minibatches": 2,
        "update_epochs": 2,
        "total_env_steps": 24,
        **train_overrides,
    }
    return make_run_config(name, train=train)


@pytest.mark.parametrize(
    ("episode_costs", "lam0", "expected"),
    [
        ((1.0, 0.0, 0.5), 0.0, 0.0125),  # EpCost 0.5: 0 + 0.05 * (0.5 - 0.25)
        ((0.0, 0.1), 0.5, 0.5 - 0.01),  # EpCost 0.05: 0.5 + 0.05 * (0.05 - 0.25)
        ((0.0,), 0.001, 0.0),  # projected onto the lower bound
        ((300.0,), 9.99, 10.0),  # projected onto lambda_max
        ((), 0.7, 0.7),  # no finished episode: lambda_c stays
    ],
)
def test_update_applies_the_lagrange_step_eq37(episode_costs, lam0, expected):
    """Eq. 37 sees EpCost, not the cost-to-go: R^c = 400 everywhere would push lambda_c up."""
    algorithm, update = update_algorithm("tasrp")
    learner = algorithm.init(jax.random.PRNGKey(1), idx.OBS_SIZE, idx.GLOBAL_STATE_SIZE + 2)
    learner = learner.replace(lagrange=jnp.asarray(lam0, jnp.float32))
    batch = synthetic_batch(
        algorithm,
        learner.actor_params,
        jax.random.PRNGKey(2),
        cost_return=400.0,
        episode_costs=episode_costs,
    )
    new, metrics = update(learner, batch, jax.random.PRNGKey(3))
    assert float(new.lagrange) == pytest.approx(expected, abs=1e-6)
    assert set(metrics) == set(algorithm.metric_names)
    # The update moved the actor and both critics.
    moved = jax.tree_util.tree_map(
        lambda a, b: bool(jnp.any(a != b)), learner.actor_params, new.actor_params
    )
    assert all(jax.tree_util.tree_leaves(moved))
    assert set(new.critic_params) == {"reward", "cost"}


def loss_of(name, params, batch, lagrange=0.7):
    config = small_config(name)
    algorithm = build_algorithm(config)
    flat = jax.tree_util.tree_map(lambda x: x.reshape((-1, *x.shape[2:])), batch)
    return tasrp_actor_loss(
        algorithm.policy,
        config.tasrp,
        tasrp_switches(config.tasrp),
        config.train,
        config.env,
        params,
        flat,
        jnp.asarray(lagrange),
    )


def actor_grads(name, params, batch, lagrange=0.7):
    return jax.grad(lambda p: loss_of(name, p, batch, lagrange)[0])(params)


def init_all(name, seed=4):
    return build_algorithm(small_config(name)).init(
        jax.random.PRNGKey(seed), idx.OBS_SIZE, idx.GLOBAL_STATE_SIZE + 2
    )


def tree_equal(a, b):
    return jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and all(
        bool(jnp.array_equal(x, y))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    )


def all_zero(tree) -> bool:
    return all(not np.asarray(x).any() for x in jax.tree_util.tree_leaves(tree))


def reported(name) -> set[str]:
    return set(build_algorithm(small_config(name)).reported_metrics)


def test_every_ablation_is_the_full_program_with_its_own_metric_names():
    """One program for the family (docs/training.md "Run batches"): every ablation has every
    head and both critics, initialised as TASRP's, computes TASRP's metrics and reports its
    own (tasrp_metric_names), and keeps the blocking reward."""
    full = init_all("tasrp")
    assert set(full.critic_params) == {"reward", "cost"}
    for name in ABLATIONS:
        algorithm = build_algorithm(small_config(name))
        assert algorithm.reward_bonus is not None and algorithm.uses_cost
        assert algorithm.metric_names == build_algorithm(small_config("tasrp")).metric_names
        assert reported(name) == set(tasrp_metric_names(small_config(name).tasrp))
        learner = init_all(name)
        assert tree_equal(learner.actor_params, full.actor_params)
        assert tree_equal(learner.critic_params, full.critic_params)
    assert reported("tasrp") == set(build_algorithm(small_config("tasrp")).metric_names)
    obs = scenes_batch()
    bonuses = {
        name: np.asarray(build_algorithm(small_config(name)).reward_bonus(obs, obs[::-1]))
        for name in ("tasrp", *ABLATIONS)
    }
    for name in ABLATIONS:
        np.testing.assert_array_equal(bonuses[name], bonuses["tasrp"])


class ThreeDenseHeads(nn.Module):
    """The reference: section 4.2's heads as three separate dense layers on the encoder."""

    @nn.compact
    def __call__(self, obs):
        features = MLP((16, 16), name="encoder")(obs)
        return (
            dense(4, POLICY_GAIN, name="tracking")(features),
            dense(2, POLICY_GAIN, name="safety")(features),
            dense(1, POLICY_GAIN, name="gate")(features)[..., 0],
        )


def test_the_one_head_matmul_is_the_three_dense_heads():
    actor = TasrpActor((16, 16), -0.7, DELTA_MAX, -20.0, -0.1)
    obs = with_id(scenes_batch())
    params = actor.init(jax.random.PRNGKey(11), obs)
    reference = ThreeDenseHeads().init(jax.random.PRNGKey(11), obs)["params"]
    own = {name: params["params"][name] for name in reference}
    jax.tree_util.tree_map(np.testing.assert_array_equal, own, reference)  # same init
    params = loud_params(build_algorithm(small_config("tasrp")))
    tracking, safety, gate = ThreeDenseHeads().apply(
        {"params": {name: params["params"][name] for name in reference}}, obs
    )
    heads = actor.apply(params, obs)
    np.testing.assert_allclose(heads.tracking, tracking, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(heads.residual, np.tanh(safety) * DELTA_MAX, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(heads.gate, jax.nn.sigmoid(gate), rtol=1e-6, atol=1e-6)


def test_no_teacher_removes_exactly_the_auxiliary_loss():
    params = loud_params(build_algorithm(small_config("tasrp")))
    batch = synthetic_batch(build_algorithm(small_config("tasrp")), params, jax.random.PRNGKey(5))
    full_loss, full_metrics = loss_of("tasrp", params, batch)
    loss, metrics = loss_of("tasrp-no-teacher", params, batch)
    actor = TasrpActor((16, 16), -0.7, DELTA_MAX, -20.0, -0.1)
    residual = actor.apply(params, with_id(batch.obs_norm)).residual
    aux = 0.30 * np.mean(np.sum((np.asarray(residual) - teacher(batch.obs)) ** 2, axis=-1))
    assert float(full_metrics["aux_loss"]) == pytest.approx(aux, rel=1e-5)
    assert float(full_loss - loss) == pytest.approx(aux, rel=1e-4)
    assert {"aux_loss", "teacher_norm"} & reported("tasrp-no-teacher") == set()
    assert "cost_surrogate" in reported("tasrp-no-teacher")


def test_no_gate_sets_the_risk_to_one_and_nothing_else():
    params = loud_params(build_algorithm(small_config("tasrp")))
    obs = scenes_batch()
    out = build_algorithm(small_config("tasrp-no-gate")).policy(params, obs, obs)
    heads = TasrpActor((16, 16), -0.7, DELTA_MAX, -20.0, -0.1).apply(params, with_id(obs))
    expected, alpha = fused_mean(heads.tracking, heads.residual, heads.gate, 1.0, 1.0)
    np.testing.assert_array_equal(np.asarray(out.mean), np.asarray(expected))
    np.testing.assert_array_equal(np.asarray(out.extras["alpha"]), np.asarray(heads.gate))
    assert {"aux_loss", "cost_surrogate", "mean_gate"} <= reported("tasrp-no-gate")
    assert "mean_risk" not in reported("tasrp-no-gate")


def test_no_residual_means_the_tracking_head_and_no_gradient_to_the_residual_heads():
    algorithm = build_algorithm(small_config("tasrp-no-residual"))
    params = loud_params(algorithm)
    obs = scenes_batch()
    out = algorithm.policy(params, obs, obs)
    actor = TasrpActor((16, 16), -0.7, DELTA_MAX, -20.0, -0.1)
    tracking = actor.apply(params, with_id(obs)).tracking
    np.testing.assert_array_equal(np.asarray(out.mean), np.asarray(tracking))
    full = build_algorithm(small_config("tasrp")).policy(params, obs, obs)
    assert np.abs(np.asarray(full.mean) - np.asarray(tracking)).max() > 1e-3
    batch = synthetic_batch(algorithm, params, jax.random.PRNGKey(7))
    grads = actor_grads("tasrp-no-residual", params, batch)["params"]
    assert all_zero(grads["safety"]) and all_zero(grads["gate"])
    assert not all_zero(grads["tracking"]) and not all_zero(grads["encoder"])
    full_grads = actor_grads("tasrp", params, batch)["params"]
    assert not all_zero(full_grads["safety"]) and not all_zero(full_grads["gate"])
    assert {"aux_loss", "mean_gate", "mean_alpha"} & reported("tasrp-no-residual") == set()
    assert "cost_surrogate" in reported("tasrp-no-residual")


@pytest.mark.parametrize("name", ["tasrp-no-cost", "tasrp-no-gate-no-cost"])
def test_no_cost_removes_the_lambda_term_and_the_cost_critic_loss(name):
    learner = init_all(name)
    assert float(learner.lagrange) == 0.0
    params = loud_params(build_algorithm(small_config("tasrp")))
    batch = synthetic_batch(build_algorithm(small_config("tasrp")), params, jax.random.PRNGKey(8))
    partner = "tasrp" if name == "tasrp-no-cost" else "tasrp-no-gate"
    with_cost, with_metrics = loss_of(partner, params, batch, lagrange=0.7)
    without, _ = loss_of(name, params, batch, lagrange=0.7)
    difference = 0.7 * float(with_metrics["cost_surrogate"])
    assert abs(difference) > 1e-4
    assert float(with_cost - without) == pytest.approx(difference, rel=1e-4)
    # The cost advantages (the cost critic's output) do not move the actor.
    shifted = batch._replace(cost_advantage=batch.cost_advantage * -3.0 + 1.0)
    assert tree_equal(actor_grads(name, params, batch), actor_grads(name, params, shifted))
    assert not tree_equal(
        actor_grads(partner, params, batch), actor_grads(partner, params, shifted)
    )
    assert {"cost_surrogate", "cost_value_loss", "mean_cost_return"} & reported(name) == set()
    # The update never moves lambda_c (costly episodes would raise it) nor the cost critic.
    algorithm, update = update_algorithm(name)
    learner = algorithm.init(jax.random.PRNGKey(1), idx.OBS_SIZE, idx.GLOBAL_STATE_SIZE + 2)
    batch = synthetic_batch(
        algorithm, learner.actor_params, jax.random.PRNGKey(2), episode_costs=(3.0, 2.0)
    )
    batch = batch._replace(cost_target=jnp.ones_like(batch.cost_target))
    new, _ = update(learner, batch, jax.random.PRNGKey(3))
    assert float(new.lagrange) == 0.0
    assert tree_equal(new.critic_params["cost"], learner.critic_params["cost"])
    assert not tree_equal(new.critic_params["reward"], learner.critic_params["reward"])
    _, full_update = update_algorithm("tasrp")
    moved, _ = full_update(learner, batch, jax.random.PRNGKey(3))
    assert float(moved.lagrange) > 0.0
    assert not tree_equal(moved.critic_params["cost"], learner.critic_params["cost"])


def test_no_gate_no_cost_combines_both_and_keeps_teacher_and_residual():
    config = small_config("tasrp-no-gate-no-cost").tasrp
    assert (config.use_explicit_risk, config.use_cost) == (False, False)
    assert (config.use_teacher, config.use_residual) == (True, True)
    assert math.isclose(config.aux_weight, 0.30)


def test_aux_weight_is_range_checked():
    assert make_run_config("tasrp", tasrp={"aux_weight": 30.0}).tasrp.aux_weight == 30.0
    with pytest.raises(ConfigError, match="tasrp.aux_weight"):
        make_run_config("tasrp", tasrp={"aux_weight": -0.3})
