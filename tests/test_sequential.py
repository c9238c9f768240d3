"""HAPPO / HATRPO sequential scheme: agent order, the factor M, the scan over agents."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import numpy as np

from tasrp.algos.sequential import (
    agent_order,
    happo_clipped_surrogate,
    happo_weighting,
    sequential_update,
    tree_put,
    tree_take,
    weighted_ratio_surrogate,
)
from tasrp.algos.trust_region import policy_mean_kl_fn, trpo_update
from tasrp.config import TrustRegionConfig

# Hand-set probability ratios new / old of three agents on a batch of two samples.
RATIOS = np.array([[2.0, 0.5], [1.5, 4.0], [3.0, 0.25]])


def test_agent_order_gives_varied_valid_permutations():
    orders = [np.asarray(jax.jit(agent_order, static_argnums=1)(jax.random.key(i), 4))
              for i in range(20)]
    for order in orders:
        assert order.dtype == np.int32
        np.testing.assert_array_equal(np.sort(order), np.arange(4))
    assert len({tuple(order) for order in orders}) >= 8  # 24 possible; a fixed order gives 1


def test_happo_weighting_is_product_of_updated_agents_ratios():
    weighting = jax.jit(happo_weighting)
    log_ratios = jnp.log(jnp.asarray(RATIOS, jnp.float32))
    np.testing.assert_allclose(
        weighting(log_ratios, jnp.array([True, False, True])), [6.0, 0.125], rtol=1e-6
    )
    np.testing.assert_array_equal(weighting(log_ratios, jnp.zeros(3, bool)), [1.0, 1.0])
    # M is a constant for the agent being updated.
    grad = jax.grad(lambda x: jnp.sum(happo_weighting(x, jnp.ones(3, bool))))(log_ratios)
    np.testing.assert_array_equal(grad, np.zeros((3, 2)))


def _planted_update():
    """Agents whose 'policy' is a table of batch log-probs; an update adds log RATIOS[i]."""

    def log_prob_fn(carry, agent_id):
        return carry["log_prob"][agent_id]

    def agent_update_fn(carry, agent_id, factor):
        shift = jnp.log(jnp.asarray(RATIOS, jnp.float32))[agent_id]
        updated = carry["log_prob"][agent_id] + shift
        return {"log_prob": carry["log_prob"].at[agent_id].set(updated)}, factor

    initial = {"log_prob": jnp.asarray([[-1.0, -2.0], [-0.5, -3.0], [-1.5, -0.7]])}
    return agent_update_fn, log_prob_fn, initial


def test_sequential_update_passes_product_of_earlier_ratios():
    agent_update_fn, log_prob_fn, initial = _planted_update()
    order = jnp.array([2, 0, 1])
    run = jax.jit(lambda o, c: sequential_update(o, agent_update_fn, log_prob_fn, c))
    carry, final_factor, seen = run(order, initial)
    # Visiting 2, 0, 1: agent 2 sees 1, agent 0 sees r_2, agent 1 sees r_2 * r_0.
    expected = np.stack([np.ones(2), RATIOS[2], RATIOS[2] * RATIOS[0]])
    np.testing.assert_allclose(seen, expected, rtol=1e-6)
    np.testing.assert_allclose(final_factor, np.prod(RATIOS, axis=0), rtol=1e-6)
    np.testing.assert_allclose(
        carry["log_prob"], initial["log_prob"] + np.log(RATIOS), rtol=1e-6
    )


def test_sequential_update_follows_random_order():
    agent_update_fn, log_prob_fn, initial = _planted_update()
    order = agent_order(jax.random.key(7), 3)
    _, _, seen = sequential_update(order, agent_update_fn, log_prob_fn, initial)
    running = np.ones(2)
    for position, agent_id in enumerate(np.asarray(order)):
        np.testing.assert_allclose(seen[position], running, rtol=1e-6)
        running = running * RATIOS[agent_id]


def test_surrogates_on_hand_numbers():
    log_new = jnp.log(jnp.array([1.5, 0.5]))
    log_old = jnp.zeros(2)
    advantage = jnp.array([1.0, -1.0])
    factor = jnp.array([2.0, 0.5])
    # Unclipped: mean(2 * 1.5 * 1, 0.5 * 0.5 * -1) = (3 - 0.25) / 2.
    np.testing.assert_allclose(
        weighted_ratio_surrogate(log_new, log_old, advantage, factor), 1.375, rtol=1e-6
    )
    # Clipped at 0.2: min(1.5, 1.2) = 1.2 and min(-0.5, -0.8) = -0.8; mean(2.4, -0.4) = 1.0.
    np.testing.assert_allclose(
        happo_clipped_surrogate(log_new, log_old, advantage, factor, 0.2), 1.0, rtol=1e-6
    )


def test_tree_take_and_put_address_one_agent():
    stacked = {"w": jnp.arange(6.0).reshape(3, 2), "b": jnp.arange(3.0)}
    agent = tree_take(stacked, jnp.int32(1))
    np.testing.assert_array_equal(agent["w"], [2.0, 3.0])
    assert float(agent["b"]) == 1.0
    replaced = tree_put(stacked, jnp.int32(2), {"w": jnp.array([9.0, 9.0]), "b": jnp.array(9.0)})
    np.testing.assert_array_equal(replaced["w"], [[0, 1], [2, 3], [9, 9]])
    np.testing.assert_array_equal(replaced["b"], [0, 1, 9])


def test_hatrpo_sweep_over_stacked_agents_under_jit():
    """Two linear Gaussian agents updated in turn by trpo_update inside sequential_update."""
    rng = np.random.default_rng(11)
    num_agents, batch, obs_dim, act_dim = 2, 32, 3, 2
    obs = jnp.asarray(rng.normal(size=(num_agents, batch, obs_dim)), jnp.float32)
    actions = jnp.asarray(rng.normal(size=(num_agents, batch, act_dim)), jnp.float32)
    advantages = jnp.asarray(rng.normal(size=batch), jnp.float32)
    stacked = {
        "w": jnp.asarray(rng.normal(size=(num_agents, obs_dim, act_dim)) * 0.3, jnp.float32),
        "log_std": jnp.full((num_agents, act_dim), -0.5, jnp.float32),
    }
    config = TrustRegionConfig(max_kl=0.01)

    def policy(params, agent_obs):
        return agent_obs @ params["w"], params["log_std"]

    def log_prob(params, agent_id):
        mean, log_std = policy(params, obs[agent_id])
        z = (actions[agent_id] - mean) * jnp.exp(-log_std)
        return jnp.sum(-0.5 * z**2 - log_std, axis=-1)

    def log_prob_fn(carry, agent_id):
        return log_prob(tree_take(carry, agent_id), agent_id)

    def agent_update_fn(carry, agent_id, factor):
        params = tree_take(carry, agent_id)
        old = jax.lax.stop_gradient(log_prob(params, agent_id))

        def objective(p):
            return weighted_ratio_surrogate(log_prob(p, agent_id), old, advantages, factor)

        kl_fn = policy_mean_kl_fn(policy, params, obs[agent_id])
        new_params, info = trpo_update(objective, kl_fn, params, config)
        gain = objective(new_params) - objective(params)
        return tree_put(carry, agent_id, new_params), (info.accepted, info.kl, gain, factor)

    order = jnp.array([1, 0])
    run = jax.jit(lambda o, c: sequential_update(o, agent_update_fn, log_prob_fn, c))
    updated, final_factor, (accepted, kls, gains, seen) = run(order, stacked)

    assert bool(jnp.all(accepted))
    assert bool(jnp.all(kls <= config.max_kl)) and bool(jnp.all(gains > 0))
    np.testing.assert_array_equal(seen[0], np.ones(batch))
    ratio_1 = jnp.exp(log_prob(tree_take(updated, 1), 1) - log_prob(tree_take(stacked, 1), 1))
    ratio_0 = jnp.exp(log_prob(tree_take(updated, 0), 0) - log_prob(tree_take(stacked, 0), 0))
    np.testing.assert_allclose(seen[1], ratio_1, rtol=1e-5)
    np.testing.assert_allclose(final_factor, ratio_1 * ratio_0, rtol=1e-5)
    assert float(jnp.max(jnp.abs(ratio_1 - 1.0))) > 1e-3  # the first agent really moved
