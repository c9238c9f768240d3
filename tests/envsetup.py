"""One pursuit env shared by the env test modules, so its batched reset and step compile once
per test session (each costs tens of seconds of CPU); likewise 1,000 layout draws per scenario.

Short episodes (7 actions) so that time-limit truncations happen in short rollouts, and low
starts (z in [0.31, 0.6] m, just above z_min = 0.3) so that minimum thrust crashes UAVs into
the floor after a spread of 2-14 actions: episodes end at many different steps.
"""

import functools

import numpy as np
import pytest

import tasrp.env as tenv  # before jax: `import tasrp` sets the CPU XLA flag
from tasrp.env.layouts import sample_layout
from tasrp.env.params import EnvParams

# isort: split
import jax
import jax.numpy as jnp

# These programs compile once per process, so every module that uses them runs on one
# pytest-xdist worker (`pytestmark = SHARED_PROGRAMS`; tests/conftest.py).
SHARED_PROGRAMS = pytest.mark.xdist_group("envsetup")

ENV = tenv.make_env(scenario="mixed", episode_actions=7, uav_start_z_range=(0.31, 0.6))
BATCH = 64

reset_batch = jax.jit(jax.vmap(ENV.reset))  # keys [BATCH, 2] -> State [BATCH]
step_batch = jax.jit(jax.vmap(ENV.step))  # State [BATCH], actions [BATCH, 2, 4] -> State


def hover(batch: int = BATCH) -> jax.Array:
    """[batch, 2, 4]: hover thrust, zero torques."""
    return jnp.zeros((batch, 2, 4)).at[..., 0].set(ENV.params.hover_command)


LAYOUT_DRAWS = 1000
LAYOUT_KEY = 2024


@functools.cache
def layout_draws(scenario: str) -> dict[str, np.ndarray]:
    """LAYOUT_DRAWS layouts of `scenario` (default EnvParams) from a fixed key, as NumPy."""
    params = EnvParams(scenario=scenario)
    # lax.map rather than vmap: the same draws, half the compile time.
    sample = jax.jit(lambda keys: jax.lax.map(lambda k: sample_layout(k, params), keys))
    layout = sample(jax.random.split(jax.random.PRNGKey(LAYOUT_KEY), LAYOUT_DRAWS))
    return {name: np.asarray(value) for name, value in layout._asdict().items()}
