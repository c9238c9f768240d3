"""The toy TASRP training config of tests/test_train_loop.py and tests/test_run_batch.py, and
one Trainer for it per process, so that the two modules share its compiled programs (a single
run's reset, init and 2-iteration chunk, and those of a batch of four), which cost tens of
seconds each on 2 cores, instead of each module compiling its own.

Real pursuit env at toy sizes: 4 envs x 4 steps an iteration, 6-action episodes (so that
rollouts run through resets), a curve point every 1.5 iterations: after iterations 1, 2, 4,
5, 7, 8 (0-based), a cadence that is not a whole number of iterations, and one that has
emitted (and emptied its window) at the end of every test's first 2-iteration chunk.
"""

import functools

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import numpy as np
import pytest

from tasrp.config import make_run_config
from tasrp.training.train import Trainer

# The programs compile once per process, so the modules that use them run on one
# pytest-xdist worker (`pytestmark = SHARED_PROGRAMS`; tests/conftest.py).
SHARED_PROGRAMS = pytest.mark.xdist_group("tinytrain")

ENVS, HORIZON = 4, 4
STEPS_PER_ITERATION = ENVS * HORIZON
ITERATIONS = 4  # the budget (make_train's whole run)
BATCH = 4  # members of every run batch of the two modules


def tiny_config(algorithm="tasrp", noise="clean", seed=0, num_envs=ENVS):
    return make_run_config(
        algorithm,
        scenario="random",
        noise=noise,
        seed=seed,
        env={"episode_actions": 6},
        train={
            "num_envs": num_envs,
            "rollout_length": HORIZON,
            "num_minibatches": 2,
            "update_epochs": 2,
            "total_env_steps": ITERATIONS * num_envs * HORIZON,
            "hidden_sizes": [16, 16],
            "curve_every_env_steps": int(1.5 * num_envs * HORIZON),
        },
    )


@functools.cache
def tiny_trainer() -> Trainer:
    """The Trainer of `tiny_config()`, shared by every test of this process."""
    return Trainer(tiny_config())


def assert_close_trees(got, want, what: str) -> None:
    """A batch member's state equal to the same run's alone, to float tolerance: batched
    matmuls may sum in another order. The learner, normalisers, keys and settings to 2e-5
    (atol 1e-5 for parameters near 0 after Adam steps of 2e-4); the env state to 1e-3, since
    the quadrotor dynamics amplify the actions' float differences (body rates up to about
    17 rad/s after two iterations), with an absolute tolerance of 1e-5 of the leaf's largest
    value (at least 1e-4): an element near 0 that sums terms of that size (accelerations up
    to about 200) carries their rounding."""
    paths = jax.tree_util.tree_flatten_with_path(got)[0]
    for (path, x), y in zip(paths, jax.tree_util.tree_leaves(want), strict=True):
        physics = path[0].name == "env_state"
        y = np.asarray(y)
        scale = float(np.abs(y).max()) if y.size and y.dtype.kind == "f" else 0.0
        np.testing.assert_allclose(
            np.asarray(x),
            y,
            rtol=1e-3 if physics else 2e-5,
            atol=max(1e-4, 1e-5 * scale) if physics else 1e-5,
            err_msg=f"{what}{jax.tree_util.keystr(path)}",
        )
