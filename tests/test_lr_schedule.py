"""train.lr_schedule kl_adaptive: skrl's KLAdaptiveLR on both optimisers after each epoch."""

from __future__ import annotations

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import pytest
from test_tasrp_algorithm import synthetic_batch, update_config

from tasrp.algos import build_algorithm
from tasrp.algos.critics import make_optimizer
from tasrp.algos.ppo import adapt_learning_rate
from tasrp.config import ConfigError, make_run_config
from tasrp.env import layout_index as idx

ADAPTIVE = {"lr_schedule": "kl_adaptive"}


def rate_of(opt_state) -> float:
    return float(opt_state.hyperparams["learning_rate"])


@pytest.mark.parametrize(
    ("rate", "kl", "expected"),
    [
        (2e-4, 0.040, 2e-4 / 1.5),  # above 2 x 0.016: divided by 1.5
        (2e-4, 0.005, 3e-4),  # below 0.016 / 2: multiplied by 1.5
        (2e-4, 0.016, 2e-4),  # between: unchanged
        (2e-4, 0.032, 2e-4),  # at 2 x threshold: not above, unchanged
        (1.2e-6, 1.0, 1e-6),  # floor min_lr
        (9e-3, 0.0, 1e-2),  # ceiling max_lr
    ],
)
def test_adapt_learning_rate_is_skrls_kl_adaptive_step(rate, kl, expected):
    train = make_run_config("mappo", train={**ADAPTIVE, "learning_rate": rate}).train
    state = make_optimizer(train).init({"w": jnp.zeros(3)})
    assert rate_of(state) == pytest.approx(rate, rel=1e-6)
    moved = adapt_learning_rate(state, jnp.float32(kl), train.kl_threshold)
    assert rate_of(moved) == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("name", ["mappo", "tasrp"])
def test_update_raises_both_rates_after_each_epoch_when_the_kl_is_small(name):
    """kl_threshold 1: every epoch's KL is far below 0.5, so each of the 2 epochs multiplies
    both rates by 1.5; the reported rate is the mean over the 4 minibatch steps."""
    algorithm = build_algorithm(update_config(name, **ADAPTIVE, kl_threshold=1.0))
    learner = algorithm.init(jax.random.PRNGKey(1), idx.OBS_SIZE, idx.GLOBAL_STATE_SIZE + 2)
    batch = synthetic_batch(algorithm, learner.actor_params, jax.random.PRNGKey(2))
    new, metrics = jax.jit(algorithm.update)(learner, batch, jax.random.PRNGKey(3))
    assert set(metrics) == set(algorithm.metric_names)
    assert "learning_rate" in algorithm.reported_metrics
    assert rate_of(new.actor_opt_state) == pytest.approx(2e-4 * 1.5**2, rel=1e-5)
    assert rate_of(new.critic_opt_state) == pytest.approx(2e-4 * 1.5**2, rel=1e-5)
    assert float(metrics["learning_rate"]) == pytest.approx(2e-4 * 1.25, rel=1e-5)


def test_the_fixed_rate_keeps_every_recorded_identity():
    fixed = make_run_config("tasrp")
    assert "lr_schedule" not in fixed.to_dict()["train"]
    assert "kl_threshold" not in fixed.to_dict()["train"]
    assert "learning_rate" not in build_algorithm(fixed).metric_names
    adaptive = make_run_config("tasrp", train=ADAPTIVE)
    assert adaptive.to_dict()["train"]["lr_schedule"] == "kl_adaptive"
    assert adaptive.config_hash() != fixed.config_hash()


@pytest.mark.parametrize(
    ("algorithm", "train"),
    [
        ("mappo", {"lr_schedule": "cosine"}),
        ("happo", ADAPTIVE),  # its sequential epochs do not step the schedule
        ("macpo", ADAPTIVE),
        ("tasrp", {**ADAPTIVE, "kl_threshold": 0.0}),
    ],
)
def test_bad_schedules_name_their_key(algorithm, train):
    key = "train.kl_threshold" if "kl_threshold" in train else "train.lr_schedule"
    with pytest.raises(ConfigError, match=key):
        make_run_config(algorithm, train=train)
