"""scripts/gate_probe.py's gate variants on a freshly initialised TASRP actor: the learned
variant is the policy itself, `open` holds the base gate at 1 and `shut` at 0, and nothing
but the gate moves; the teacher variant adds M(alpha_max r delta_tea) on planted observations.
Its rates on planted episode statistics follow by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from entrypoint import load_script

from tasrp.algos import observation_geometry as obs_geo
from tasrp.algos.tasrp import TasrpActor
from tasrp.config import make_run_config
from tasrp.contract import EvaluationRow
from tasrp.env import layout_index as idx
from tasrp.training.episode_stats import initial_stats, round_metrics
from tasrp.training.train import PolicyParams

gate_probe = load_script("gate_probe")


def test_the_variants_hold_the_gate_and_change_nothing_else():
    actor = TasrpActor(hidden_sizes=(32, 32), init_log_std=-0.7, residual_max=0.22,
                       min_log_std=-20.0, max_log_std=-0.1)  # fmt: skip
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 2, 57))
    params = actor.init(jax.random.PRNGKey(0), obs)
    variants = gate_probe.gate_variants(PolicyParams(params, None))
    assert list(variants) == ["learned", "open", "shut"]
    heads = [actor.apply(variant.actor_params, obs) for variant in variants.values()]
    learned, opened, shut = heads
    reference = actor.apply(params, obs)
    np.testing.assert_array_equal(learned.gate, reference.gate)
    assert float(reference.gate.min()) > 0.0 and float(reference.gate.max()) < 1.0
    np.testing.assert_array_equal(opened.gate, jnp.ones_like(reference.gate))
    assert float(shut.gate.max()) < 1e-16  # sigmoid(logit - 40): no residual to float32 precision
    for variant in heads:
        np.testing.assert_array_equal(variant.tracking, reference.tracking)
        np.testing.assert_array_equal(variant.residual, reference.residual)
        np.testing.assert_array_equal(variant.log_std, reference.log_std)


def test_rates_are_the_shares_of_episodes():
    stats = initial_stats((4,))._replace(
        length=np.array([10, 10, 10, 10]),
        captured_any=np.array([True, True, False, True]),
        crash_obstacle=np.array([False, True, True, False]),
        crash_boundary=np.array([False, False, False, True]),
        collision_uav=np.array([False, False, False, False]),
    )
    row = EvaluationRow(scenario="random", round=0, **round_metrics(stats, 0.02))
    assert gate_probe.rates(row) == {
        "success": 0.75, "obstacle_crash": 0.5, "boundary_crash": 0.25, "collision": 0.0
    }


def _planted_observations(key: jax.Array) -> jax.Array:
    """obs [32, 2, 55]: uniform features, with every obstacle slot active, 0.3 m in radius,
    full height and within 1.8 m of the UAV (made up, so that risk and teacher are not 0)."""
    obs = jax.random.uniform(key, (32, 2, 55), minval=-1.0, maxval=1.0)
    first = idx.OBSTACLES.start
    for slot in range((idx.OBSTACLES.stop - first) // idx.OBSTACLE_FEATURES):
        base = first + slot * idx.OBSTACLE_FEATURES
        obs = obs.at[..., base : base + 3].multiply(0.3)
        obs = obs.at[..., base + 3 : base + 6].set(jnp.array([0.1, 1.0, 1.0]))
    return obs


def test_the_teacher_variant_adds_the_risk_gated_teacher_to_roll_and_pitch():
    config = make_run_config("tasrp")
    obs = _planted_observations(jax.random.PRNGKey(3))
    tracking = jax.random.normal(jax.random.PRNGKey(4), obs.shape[:-1] + (4,))
    apply = gate_probe.teacher_apply(config, lambda _params, _obs: tracking)
    got = np.asarray(apply(None, obs))
    risk = np.asarray(obs_geo.explicit_risk(obs, config.env, config.tasrp))
    teacher = np.asarray(obs_geo.teacher_residual(obs, config.env, config.tasrp))
    assert (risk > 0).mean() > 0.5 and np.abs(teacher).max() > 0.01  # the probe can act
    np.testing.assert_allclose(got[..., [0, 3]], np.asarray(tracking)[..., [0, 3]], rtol=1e-6)
    expected = config.tasrp.alpha_max * risk[..., None] * teacher
    np.testing.assert_allclose(got[..., 1:3] - np.asarray(tracking)[..., 1:3], expected,
                               atol=1e-6)  # fmt: skip
