"""Trust-region primitives: KL, conjugate gradient, Fisher-vector product, step, line search."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from tasrp.algos.sequential import weighted_ratio_surrogate
from tasrp.algos.trust_region import (
    backtracking_line_search,
    conjugate_gradient,
    diag_gaussian_kl,
    fisher_vector_product,
    flat_grad,
    mean_diag_gaussian_kl,
    policy_mean_kl_fn,
    trpo_update,
    trust_region_step,
)
from tasrp.config import TrustRegionConfig


def _numpy_gaussian_kl(mean_old, std_old, mean_new, std_new):
    """KL(N_old || N_new) from the multivariate formula with explicit covariance matrices."""
    cov_old, cov_new = np.diag(std_old**2), np.diag(std_new**2)
    inv_new = np.linalg.inv(cov_new)
    diff = mean_new - mean_old
    k = mean_old.shape[0]
    return 0.5 * (
        np.trace(inv_new @ cov_old)
        + diff @ inv_new @ diff
        - k
        + np.log(np.linalg.det(cov_new) / np.linalg.det(cov_old))
    )


def test_kl_matches_closed_form_with_broadcast_log_std():
    rng = np.random.default_rng(0)
    mean_old, mean_new = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    log_std_old, log_std_new = rng.normal(size=3) * 0.5, rng.normal(size=3) * 0.5
    kl = jax.jit(diag_gaussian_kl)(mean_old, log_std_old, mean_new, log_std_new)
    assert kl.shape == (5,)
    expected = [
        _numpy_gaussian_kl(mean_old[i], np.exp(log_std_old), mean_new[i], np.exp(log_std_new))
        for i in range(5)
    ]
    np.testing.assert_allclose(kl, expected, rtol=1e-5, atol=1e-6)
    mean_kl = jax.jit(mean_diag_gaussian_kl)(mean_old, log_std_old, mean_new, log_std_new)
    np.testing.assert_allclose(mean_kl, np.mean(expected), rtol=1e-5)


def test_kl_matches_monte_carlo_estimate():
    rng = np.random.default_rng(1)
    mean_old, mean_new = np.array([0.2, -0.1, 0.5]), np.array([-0.3, 0.4, 0.5])
    std_old, std_new = np.array([0.6, 1.1, 0.9]), np.array([0.8, 0.7, 1.3])
    samples = mean_old + std_old * rng.normal(size=(400_000, 3))

    def log_density(x, mean, std):
        return np.sum(-0.5 * ((x - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi), -1)

    mc = np.mean(log_density(samples, mean_old, std_old) - log_density(samples, mean_new, std_new))
    kl = diag_gaussian_kl(mean_old, np.log(std_old), mean_new, np.log(std_new))
    assert abs(float(kl) - mc) < 0.01 * max(1.0, mc)
    assert float(kl) > 0.1  # a non-trivial pair, so the comparison means something


def test_kl_of_identical_gaussians_is_zero():
    mean = jnp.array([[0.3, -1.0]])
    log_std = jnp.array([0.1, -0.4])
    np.testing.assert_array_equal(diag_gaussian_kl(mean, log_std, mean, log_std), [0.0])


def _random_spd(rng, size, low, high):
    basis, _ = np.linalg.qr(rng.normal(size=(size, size)))
    return (basis * rng.uniform(low, high, size=size)) @ basis.T


@pytest.mark.parametrize(
    ("low", "high", "iterations"), [(1.0, 10.0, 20), (1.0, 2.0, 10)], ids=["random", "well"]
)
def test_conjugate_gradient_solves_spd_system(low, high, iterations):
    rng = np.random.default_rng(2)
    matrix = _random_spd(rng, 20, low, high)
    rhs = rng.normal(size=20)
    matrix_j, rhs_j = jnp.asarray(matrix, jnp.float32), jnp.asarray(rhs, jnp.float32)
    solve = jax.jit(lambda b: conjugate_gradient(lambda v: matrix_j @ v, b, iterations))
    solution = np.asarray(solve(rhs_j), np.float64)
    exact = np.linalg.solve(matrix, rhs)
    assert np.linalg.norm(solution - exact) / np.linalg.norm(exact) < 1e-5


def test_conjugate_gradient_is_finite_after_early_convergence():
    rhs = jnp.array([1.0, -2.0, 0.5])
    # 3 I is solved exactly by the first iteration; the remaining nine must not divide 0 by 0.
    solution = jax.jit(lambda b: conjugate_gradient(lambda v: 3.0 * v, b, 10))(rhs)
    np.testing.assert_allclose(solution, rhs / 3.0, rtol=1e-6)
    zero = jax.jit(lambda b: conjugate_gradient(lambda v: 3.0 * v, b, 10))(jnp.zeros(3))
    np.testing.assert_array_equal(zero, np.zeros(3))


def test_conjugate_gradient_stops_updating_below_tolerance():
    matrix = jnp.diag(jnp.array([1.0, 4.0, 9.0]))
    rhs = jnp.array([1.0, 1.0, 1.0])
    # With a huge tolerance nothing is updated: x stays at the zero start.
    frozen = conjugate_gradient(lambda v: matrix @ v, rhs, 10, residual_tol=10.0)
    np.testing.assert_array_equal(frozen, np.zeros(3))


def _gaussian_mlp(params, obs):
    hidden = jnp.tanh(obs @ params["w1"] + params["b1"])
    return hidden @ params["w2"] + params["b2"], params["log_std"]


def _tiny_policy(seed):
    rng = np.random.default_rng(seed)
    params = {
        "w1": jnp.asarray(rng.normal(size=(3, 4)), jnp.float32),
        "b1": jnp.asarray(rng.normal(size=4) * 0.1, jnp.float32),
        "w2": jnp.asarray(rng.normal(size=(4, 2)), jnp.float32),
        "b2": jnp.asarray(rng.normal(size=2) * 0.1, jnp.float32),
        "log_std": jnp.asarray([-0.3, 0.2], jnp.float32),
    }
    obs = jnp.asarray(rng.normal(size=(16, 3)), jnp.float32)
    return params, obs


def test_fisher_vector_product_matches_explicit_hessian_and_fisher():
    params, obs = _tiny_policy(3)
    flat, unravel = ravel_pytree(params)
    kl_fn = policy_mean_kl_fn(_gaussian_mlp, params, obs)
    damping = 0.1
    vector = jnp.asarray(np.random.default_rng(4).normal(size=flat.shape[0]), jnp.float32)
    fvp_value = jax.jit(lambda v: fisher_vector_product(kl_fn, params, damping)(v))(vector)

    hessian = jax.jit(jax.hessian(lambda p: kl_fn(unravel(p))))(flat)
    np.testing.assert_allclose(
        fvp_value, hessian @ vector + damping * vector, rtol=1e-4, atol=1e-5
    )

    # Independent route: the Gaussian Fisher matrix from first derivatives only,
    # mean_i J_mu_i' diag(1 / sigma^2) J_mu_i + 2 J_logstd' J_logstd.
    def outputs(p):
        mean, log_std = _gaussian_mlp(unravel(p), obs)
        return mean, log_std

    jac_mean, jac_log_std = jax.jit(jax.jacobian(outputs))(flat)  # [B, act, n], [act, n]
    precision = np.exp(-2.0 * np.asarray(params["log_std"]))
    fisher = np.einsum("bai,a,baj->ij", jac_mean, precision, jac_mean) / obs.shape[0]
    fisher += 2.0 * np.asarray(jac_log_std).T @ np.asarray(jac_log_std)
    np.testing.assert_allclose(
        fvp_value, fisher @ np.asarray(vector) + damping * np.asarray(vector), rtol=1e-4, atol=1e-5
    )


def test_trust_region_step_hits_kl_edge_along_natural_gradient():
    hessian = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 3.0]])
    grad = np.array([1.0, -0.5, 2.0])
    max_kl = 0.01
    matrix = jnp.asarray(hessian, jnp.float32)
    step, expected = jax.jit(
        lambda g: trust_region_step(g, lambda v: matrix @ v, max_kl)
    )(jnp.asarray(grad, jnp.float32))
    natural = np.linalg.solve(hessian, grad)
    q = grad @ natural
    np.testing.assert_allclose(step, np.sqrt(2 * max_kl / q) * natural, rtol=1e-5)
    np.testing.assert_allclose(0.5 * step @ hessian @ step, max_kl, rtol=1e-5)
    np.testing.assert_allclose(expected, np.sqrt(2 * max_kl * q), rtol=1e-5)


def test_trust_region_step_of_zero_gradient_is_zero():
    step, expected = trust_region_step(jnp.zeros(3), lambda v: 2.0 * v, 0.01)
    np.testing.assert_array_equal(step, np.zeros(3))
    assert float(expected) == 0.0


def _quadratic_kl(flat):
    return 0.5 * jnp.dot(flat, flat)


def _search(objective_fn, full_step, max_kl, expected_improve=1.0, accept_ratio=0.0):
    search = jax.jit(
        lambda step: backtracking_line_search(
            objective_fn, _quadratic_kl, jnp.zeros_like(step), step, expected_improve, max_kl,
            steps=10, decay=0.8, accept_ratio=accept_ratio,
        )
    )
    return search(jnp.asarray(full_step, jnp.float32))


def test_line_search_rejects_step_breaking_kl_bound():
    direction = jnp.array([1.0, 2.0]) / np.sqrt(5.0)
    # Full-step KL = 100 delta; even 0.8^9 leaves 100 * 0.8^18 = 1.8 delta.
    full_step = direction * np.sqrt(2 * 100 * 0.01)
    new, accepted, fraction = _search(lambda x: jnp.dot(direction, x), full_step, 0.01)
    assert not bool(accepted)
    assert float(fraction) == 0.0
    np.testing.assert_array_equal(new, np.zeros(2))


def test_line_search_rejects_step_that_does_not_improve():
    gradient = jnp.array([1.0, -1.0])
    new, accepted, fraction = _search(lambda x: jnp.dot(gradient, x), -0.01 * gradient, 0.01)
    assert not bool(accepted)
    assert float(fraction) == 0.0
    np.testing.assert_array_equal(new, np.zeros(2))


def test_line_search_shrinks_until_kl_bound_holds():
    direction = jnp.array([0.6, 0.8])
    full_step = direction * np.sqrt(2 * 1.5 * 0.01)  # KL 1.5 delta; at 0.8: 0.96 delta
    new, accepted, fraction = _search(lambda x: jnp.dot(direction, x), full_step, 0.01)
    assert bool(accepted)
    np.testing.assert_allclose(fraction, 0.8, rtol=1e-6)
    np.testing.assert_allclose(new, 0.8 * full_step, rtol=1e-6)


def test_line_search_shrinks_until_objective_improves():
    # f(x) = x - x^2 from 0 with full step 2: f < 0 for fractions 1, .8, .64, .512
    # (x = 2, 1.6, 1.28, 1.024) and f(0.8192) = 0.148 > 0 at fraction 0.8^4.
    new, accepted, fraction = _search(lambda x: x[0] - x[0] ** 2, [2.0], max_kl=10.0)
    assert bool(accepted)
    np.testing.assert_allclose(fraction, 0.8**4, rtol=1e-6)
    np.testing.assert_allclose(new, [2.0 * 0.8**4], rtol=1e-6)


def test_line_search_accepts_full_step_and_honours_accept_ratio():
    gradient = jnp.array([0.0, 1.0])
    full_step = jnp.array([0.0, 0.1])  # true improvement 0.1 at fraction 1, KL 0.005
    _, accepted, fraction = _search(lambda x: jnp.dot(gradient, x), full_step, 0.01)
    assert bool(accepted) and float(fraction) == 1.0
    # Improvement 0.1 * t must exceed 0.5 * t * expected: 0.15 passes, 0.4 never does.
    _, accepted, _ = _search(lambda x: jnp.dot(gradient, x), full_step, 0.01, 0.15, 0.5)
    assert bool(accepted)
    _, accepted, _ = _search(lambda x: jnp.dot(gradient, x), full_step, 0.01, 0.4, 0.5)
    assert not bool(accepted)


def test_trpo_update_takes_the_natural_gradient_step_on_a_policy():
    params, obs = _tiny_policy(5)
    rng = np.random.default_rng(6)
    actions = jnp.asarray(rng.normal(size=(16, 2)), jnp.float32)
    advantages = jnp.asarray(rng.normal(size=16), jnp.float32)
    factor = jnp.asarray(rng.uniform(0.5, 1.5, size=16), jnp.float32)

    def log_prob(p):
        mean, log_std = _gaussian_mlp(p, obs)
        return jnp.sum(-0.5 * ((actions - mean) / jnp.exp(log_std)) ** 2 - log_std, -1)

    old_log_prob = jax.lax.stop_gradient(log_prob(params))

    def objective(p):
        return weighted_ratio_surrogate(log_prob(p), old_log_prob, advantages, factor)

    config = TrustRegionConfig(max_kl=0.01, cg_iterations=40, cg_damping=0.1)
    kl_fn = policy_mean_kl_fn(_gaussian_mlp, params, obs)
    new_params, info = jax.jit(lambda p: trpo_update(objective, kl_fn, p, config))(params)

    assert bool(info.accepted)
    assert float(info.kl) <= config.max_kl
    assert float(objective(new_params)) > float(objective(params))
    # The full step from an explicit (F + damping I)^-1 g; the update is a line-search fraction.
    flat, unravel = ravel_pytree(params)
    fisher = np.asarray(jax.jit(jax.hessian(lambda p: kl_fn(unravel(p))))(flat), np.float64)
    fisher += config.cg_damping * np.eye(flat.shape[0])
    grad = np.asarray(flat_grad(objective, params), np.float64)
    natural = np.linalg.solve(fisher, grad)
    full_step = np.sqrt(2 * config.max_kl / (grad @ natural)) * natural
    moved = np.asarray(ravel_pytree(new_params)[0] - flat)
    np.testing.assert_allclose(moved, float(info.step_fraction) * full_step, rtol=2e-3, atol=1e-6)
