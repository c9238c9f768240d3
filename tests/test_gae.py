"""GAE (Eqs. 30-31) against plain Python loops, with failures and truncations mixed in."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax.numpy as jnp
import numpy as np

from tasrp.algos.gae import generalized_advantages

GAMMA, LAM = 0.99, 0.95


def random_rollout(seed: int, steps: int = 40, envs: int = 6, agents: int = 2):
    """Random rewards and values; episode ends drawn per env, a third of them failures."""
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(steps, envs, agents)).astype(np.float32)
    values = rng.normal(size=(steps, envs, agents)).astype(np.float32)
    # V of the state after each step: the next step's V unless the episode ended, else V of the
    # pre-reset final state (an independent draw); the last step bootstraps from a fresh draw.
    final_values = rng.normal(size=(steps, envs, agents)).astype(np.float32)
    done = rng.random((steps, envs)) < 0.15
    failure = done & (rng.random((steps, envs)) < 0.4)
    next_values = np.empty_like(values)
    next_values[:-1] = values[1:]
    next_values[-1] = rng.normal(size=(envs, agents))
    next_values[done] = final_values[done]
    return rewards, values, next_values, done, failure


def reference_loop(rewards, values, next_values, done, failure, gamma, lam):
    steps, envs, agents = rewards.shape
    advantages = np.zeros_like(rewards, dtype=np.float64)
    for b in range(envs):
        for a in range(agents):
            running = 0.0
            for t in reversed(range(steps)):
                if done[t, b]:
                    running = 0.0  # a new episode starts at t + 1
                bootstrap = 0.0 if failure[t, b] else next_values[t, b, a]
                delta = rewards[t, b, a] + gamma * bootstrap - values[t, b, a]
                running = delta + gamma * lam * running
                advantages[t, b, a] = running
    return advantages


def run_gae(rewards, values, next_values, done, failure, gamma=GAMMA, lam=LAM):
    adv, ret = generalized_advantages(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(failure, jnp.float32)[..., None],
        jnp.asarray(done, jnp.float32)[..., None],
        gamma,
        lam,
    )
    return np.asarray(adv), np.asarray(ret)


def test_gae_matches_python_loop_with_failures_and_truncations():
    for seed in range(3):
        rewards, values, next_values, done, failure = random_rollout(seed)
        assert failure.any() and (done & ~failure).any()
        adv, ret = run_gae(rewards, values, next_values, done, failure)
        expected = reference_loop(rewards, values, next_values, done, failure, GAMMA, LAM)
        np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ret, expected + values, rtol=1e-5, atol=1e-5)


def test_lambda_one_returns_are_discounted_sums_with_truncation_bootstrap():
    """With lambda = 1 the return is the discounted reward sum to the episode end, plus
    gamma^k V(final state) on a truncation, nothing on a failure, V(s_T) at the rollout end."""
    rewards, values, next_values, done, failure = random_rollout(7, steps=25, envs=4)
    _, ret = run_gae(rewards, values, next_values, done, failure, lam=1.0)
    steps, envs, agents = rewards.shape
    for b in range(envs):
        for a in range(agents):
            for t in range(steps):
                total, discount = 0.0, 1.0
                for k in range(t, steps):
                    total += discount * rewards[k, b, a]
                    discount *= GAMMA
                    if done[k, b] or k == steps - 1:
                        if not failure[k, b]:
                            total += discount * next_values[k, b, a]
                        break
                np.testing.assert_allclose(ret[t, b, a], total, rtol=1e-4, atol=1e-4)


def test_failure_drops_bootstrap_truncation_keeps_it():
    """A one-step hand case: r = 1, V(s) = 0, V(s') = 10."""
    ones, zeros, tens = np.ones((1, 1, 1)), np.zeros((1, 1, 1)), np.full((1, 1, 1), 10.0)
    end = np.ones((1, 1), bool)
    _, failed = run_gae(ones, zeros, tens, end, end)
    _, truncated = run_gae(ones, zeros, tens, end, ~end)
    assert failed.item() == 1.0
    np.testing.assert_allclose(truncated.item(), 1.0 + GAMMA * 10.0, rtol=1e-6)
