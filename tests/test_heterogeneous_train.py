"""HAPPO, HATRPO and MACPO states in the training loop at toy sizes.

The loop itself is the same for every algorithm; what differs is the learner state (HAPPO:
stacked actors with per-agent Adam states; HATRPO / MACPO: no actor optimiser state, MACPO a
cost critic). Every algorithm's initial state round-trips through a checkpoint; MACPO, the
largest state, runs a vmapped seed batch that resumes exactly from a checkpoint and stops on
a planted NaN naming the seed. Compiling one chunk costs about a minute on two cores (the env
step dominates), so only MACPO compiles one here; HAPPO and HATRPO run the single-seed loop in
tests/test_learning.py, and every update's vmap over seeds is checked against the seeds one by
one in tests/test_happo.py and tests/test_hatrpo_macpo.py."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tinytrain import BATCH, SHARED_PROGRAMS, tiny_config

from tasrp.algos import build_algorithm
from tasrp.training.train import (
    CheckpointError,
    Trainer,
    TrainingDivergedError,
    load_checkpoint,
    save_checkpoint,
    seed_key,
)

ALGORITHMS = ["happo", "hatrpo", "macpo"]
# tests/tinytrain.py's toy config and its batch of 4: the env reset of MACPO's seed batch is
# the batch reset that tests/test_run_batch.py and tests/test_train_loop.py compile (it
# depends on the env and the batch alone), and the modules share one xdist worker.
pytestmark = SHARED_PROGRAMS


def leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(la, lb, strict=True)
    )


def poison(state):
    """NaN in one weight of agent 1's actor (leaves are [A, ...])."""
    params = state.learner.actor_params
    mean = params["params"]["mean"]
    bad = {**mean, "kernel": mean["kernel"].at[1, 0, 0].set(jnp.nan)}
    new_params = {"params": {**params["params"], "mean": bad}}
    return state.replace(learner=state.learner.replace(actor_params=new_params))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_learner_state_round_trips_through_a_checkpoint(algorithm, tmp_path):
    def learner_template(name):
        init = build_algorithm(tiny_config(name)).init
        return jax.eval_shape(lambda key: init(key, 55, 59), seed_key(0))

    learner = build_algorithm(tiny_config(algorithm)).init(seed_key(3), 55, 59)
    path = save_checkpoint(tmp_path / "learner.ckpt", learner)
    loaded = load_checkpoint(path, learner_template(algorithm))
    assert leaves_equal(loaded, learner)
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(learner)
    for name in ALGORITHMS:
        if name != algorithm:  # another algorithm's learner does not load
            with pytest.raises(CheckpointError):
                load_checkpoint(path, learner_template(name))


def test_macpo_seed_batch_trains_resumes_exactly_and_stops_on_nan(tmp_path):
    trainer = Trainer(tiny_config("macpo"))
    keys = jnp.stack([seed_key(1 + i) for i in range(BATCH)])
    start = trainer.init_batch([trainer.config] * BATCH, keys)
    first, metrics = trainer.run_chunk_batch(start, 1)
    assert set(metrics["learner"]) == set(trainer.algorithm.metric_names)
    seeds = Trainer.member_states(first)
    assert not leaves_equal(seeds[0].learner.actor_params, seeds[1].learner.actor_params)
    assert not leaves_equal(first.learner.actor_params, start.learner.actor_params)

    path = save_checkpoint(tmp_path / "seeds.ckpt", first)
    resumed = load_checkpoint(path, trainer.state_template(batch_size=BATCH))
    uninterrupted, metrics_a = trainer.run_chunk_batch(first, 1)
    again, metrics_b = trainer.run_chunk_batch(resumed, 1)
    assert leaves_equal(again, uninterrupted) and leaves_equal(metrics_a, metrics_b)
    np.testing.assert_array_equal(metrics_b["iteration"], [[1]] * BATCH)

    seeds[1] = poison(seeds[1])
    with pytest.raises(TrainingDivergedError) as raised:
        trainer.run_chunk_batch(Trainer.stack_members(seeds), 1)
    assert raised.value.seed_index == 1 and raised.value.iteration == 1
    assert "actor_params" in raised.value.quantities
