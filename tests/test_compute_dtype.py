"""`train.compute_dtype` (docs/training.md "Precision"): bfloat16 hidden layers with float32
parameters, heads and gradients; float32 leaves every recorded run's identity as it was."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
import pytest

from tasrp.algos.networks import MLP
from tasrp.algos.registry import build_algorithm
from tasrp.config import ConfigError, config_from_json, make_run_config

OBS = 55
CRITIC = 60
SMALL = {"hidden_sizes": [32, 32]}
# The config hash of `make_run_config("tasrp")`, as every run of the paper grids' kind was
# recorded before the field existed (registry/results.db).
TASRP_DEFAULT_HASH = "a12dab4e1b1e08326da4a80783c6e2afe3ad80040139ea3936cdd93ace6fb47b"


def _dot_dtypes(fn, *args) -> set[str]:
    """The operand dtypes of every dot_general in `fn`'s jaxpr (nested jaxprs included)."""
    found: set[str] = set()

    def walk(jaxpr) -> None:
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                found.update(str(v.aval.dtype) for v in eqn.invars)
            for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                walk(sub)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return found


def test_float32_is_left_out_of_the_identity_and_bfloat16_is_part_of_it():
    plain = make_run_config("tasrp")
    assert plain.train.compute_dtype == "float32"
    assert "compute_dtype" not in plain.canonical_json()
    assert plain.config_hash() == TASRP_DEFAULT_HASH
    low = make_run_config("tasrp", train={"compute_dtype": "bfloat16"})
    assert '"compute_dtype":"bfloat16"' in low.canonical_json()
    assert low.config_hash() != plain.config_hash()
    assert config_from_json(low.canonical_json()) == low
    assert config_from_json(plain.canonical_json()) == plain


@pytest.mark.parametrize("bad", ["float16", "bf16", 16])
def test_an_unknown_compute_dtype_names_the_key(bad):
    with pytest.raises(ConfigError, match="train.compute_dtype"):
        make_run_config("mappo", train={"compute_dtype": bad})


def test_bfloat16_runs_the_hidden_matmuls_low_and_returns_float32():
    x = jax.random.normal(jax.random.PRNGKey(0), (8, OBS))
    low, full = MLP((32, 32), "bfloat16"), MLP((32, 32))
    params = full.init(jax.random.PRNGKey(1), x)
    assert _dot_dtypes(lambda p: low.apply(p, x), params) == {"bfloat16"}
    assert _dot_dtypes(lambda p: full.apply(p, x), params) == {"float32"}
    out_low, out_full = low.apply(params, x), full.apply(params, x)
    assert out_low.dtype == jnp.float32
    # bfloat16 keeps 8 significant bits: a relative error of a few 2^-8 per layer.
    scale = float(jnp.max(jnp.abs(out_full)))
    assert 0 < float(jnp.max(jnp.abs(out_low - out_full))) < 0.05 * scale


def _outputs(algorithm: str, dtype: str) -> tuple[np.ndarray, float]:
    """The policy mean `[4, 2, 4]` and summed values of `algorithm`'s fresh learner at `dtype`,
    after checking that its parameters and both gradients are float32 and its actor's
    matmuls run in `dtype`."""
    config = make_run_config(algorithm, train={**SMALL, "compute_dtype": dtype})
    learner = build_algorithm(config)
    state = learner.init(jax.random.PRNGKey(0), OBS, CRITIC)
    obs = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (4, 2, OBS))
    critic_input = jax.random.normal(jax.random.PRNGKey(2), (4, 2, CRITIC))

    def value_sum(params):
        return sum(jnp.sum(v) for v in learner.values(params, critic_input).values())

    def mean_sum(params):
        return jnp.sum(learner.policy(params, obs, obs).mean)

    grads = (jax.grad(mean_sum)(state.actor_params), jax.grad(value_sum)(state.critic_params))
    leaves = jax.tree.leaves((state, grads))
    floats = {x.dtype for x in leaves if jnp.issubdtype(x.dtype, jnp.floating)}
    assert floats == {jnp.dtype(jnp.float32)}
    assert dtype in _dot_dtypes(mean_sum, state.actor_params)
    mean = learner.policy(state.actor_params, obs, obs).mean
    assert mean.dtype == jnp.float32
    return np.asarray(mean), float(value_sum(state.critic_params))


@pytest.mark.parametrize("algorithm", ["mappo", "tasrp", "happo"])
def test_every_algorithm_keeps_float32_parameters_gradients_and_outputs(algorithm):
    full, low = _outputs(algorithm, "float32"), _outputs(algorithm, "bfloat16")
    # Same parameters (the dtype does not enter the initialisation), nearly the same outputs.
    np.testing.assert_allclose(low[0], full[0], atol=2e-3)
    assert low[1] == pytest.approx(full[1], rel=0.05, abs=0.05)
