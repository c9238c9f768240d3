"""bench/update_profile.py times the pieces of an update read from the update itself: the
actor loss, critics and optimisers it captures must be the ones `algorithm.update` runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bench.update_profile import update_parts
from tasrp.algos import build_algorithm, ppo
from tasrp.algos.base import Batch
from tasrp.algos.tasrp import tasrp_actor_loss, tasrp_switches
from tasrp.config import make_run_config

OBS, CRITIC_INPUT, AGENTS, ACT = 55, 40, 2, 4


def random_batch(key: jax.Array, steps: int, envs: int) -> Batch:
    """A Batch `[T, B, A, ...]` of standard normal floats (log_std kept near the init)."""
    shapes = {
        "obs": (OBS,),
        "obs_norm": (OBS,),
        "critic_input": (CRITIC_INPUT,),
        "action": (ACT,),
        "mean": (ACT,),
        "log_std": (ACT,),
    }
    keys = jax.random.split(key, len(Batch._fields))
    fields = {
        name: jax.random.normal(k, (steps, envs, AGENTS, *shapes.get(name, ())))
        for name, k in zip(Batch._fields, keys, strict=True)
    }
    fields["log_std"] = -0.5 + 0.1 * fields["log_std"]
    return Batch(**fields)


def learner_and_batch(algorithm: str):
    config = make_run_config(algorithm, train={"num_envs": 4, "hidden_sizes": (16, 16)})
    algo = build_algorithm(config)
    learner = algo.init(jax.random.PRNGKey(1), OBS, CRITIC_INPUT)
    return config, algo, learner, random_batch(jax.random.PRNGKey(2), 24, 4)


def test_captured_parts_are_the_whole_mappo_update() -> None:
    """MAPPO's update is ppo_update on its parts: the two programs trace to one jaxpr."""
    config, algo, learner, batch = learner_and_batch("mappo")
    key = jax.random.PRNGKey(3)

    parts = update_parts(algo, learner, batch)

    assert parts is not None and parts.train == config.train
    rebuilt = jax.make_jaxpr(lambda l, b, k: ppo.ppo_update(l, b, k, **parts._asdict()))
    assert str(rebuilt(learner, batch, key)) == str(
        jax.make_jaxpr(algo.update)(learner, batch, key)
    )


def test_captured_tasrp_loss_is_eq36_with_teacher_and_cost() -> None:
    """TASRP's captured actor loss is Eq. 36 of its config (teacher and cost terms on), and
    its critics include the cost critic."""
    config, algo, learner, batch = learner_and_batch("tasrp")
    minibatch = jax.tree_util.tree_map(lambda x: x[0], batch)  # [B, A, ...]
    lagrange = jnp.asarray(0.7)

    parts = update_parts(algo, learner, batch)

    assert parts is not None and parts.critics.uses_cost
    expected = tasrp_actor_loss(
        algo.policy,
        config.tasrp,
        tasrp_switches(config.tasrp),
        config.train,
        config.env,
        learner.actor_params,
        minibatch,
        lagrange,
    )
    got = parts.actor_loss(learner.actor_params, minibatch, lagrange)
    assert set(got[1]) == set(expected[1]) >= {"aux_loss", "cost_surrogate"}
    np.testing.assert_allclose(float(got[0]), float(expected[0]), rtol=1e-6)
    assert np.isfinite(float(got[0]))


def test_no_parts_for_updates_outside_ppo_update() -> None:
    _, algo, learner, batch = learner_and_batch("happo")
    assert update_parts(algo, learner, batch) is None
