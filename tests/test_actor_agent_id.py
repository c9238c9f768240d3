"""The shared actor's agent id (`train.actor_agent_id`, docs/training.md): MAPPO's and the
TASRP family's one actor then tells the two UAVs apart on identical observations."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import numpy as np
import pytest

from tasrp.algos.networks import actor_input
from tasrp.algos.registry import build_algorithm
from tasrp.config import ConfigError, make_run_config

OBS = 55
SMALL = {"hidden_sizes": [16]}


def _means(algorithm: str, with_id: bool) -> tuple[np.ndarray, dict]:
    config = make_run_config(algorithm, train={**SMALL, "actor_agent_id": with_id})
    learner = build_algorithm(config)
    state = learner.init(jax.random.PRNGKey(0), OBS, 60)
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, 1, OBS))
    same = np.broadcast_to(obs, (3, 2, OBS))  # both agents see the same values
    out = learner.policy(state.actor_params, same, same)
    return np.asarray(out.mean), state.actor_params


def test_actor_input_appends_each_agents_one_hot_id():
    obs = np.zeros((5, 2, OBS), np.float32)
    got = np.asarray(actor_input(obs, True))
    assert got.shape == (5, 2, OBS + 2)
    np.testing.assert_array_equal(got[:, 0, OBS:], [[1.0, 0.0]] * 5)
    np.testing.assert_array_equal(got[:, 1, OBS:], [[0.0, 1.0]] * 5)
    assert actor_input(obs, False) is obs


@pytest.mark.parametrize("algorithm", ["mappo", "tasrp"])
def test_the_shared_actor_tells_the_agents_apart_only_with_the_id(algorithm):
    without, params = _means(algorithm, False)
    np.testing.assert_array_equal(without[:, 0], without[:, 1])
    with_id, params_id = _means(algorithm, True)
    assert np.abs(with_id[:, 0] - with_id[:, 1]).max() > 0
    widths = [leaf.shape[0] for leaf in jax.tree.leaves(params) if leaf.ndim == 2]
    widths_id = [leaf.shape[0] for leaf in jax.tree.leaves(params_id) if leaf.ndim == 2]
    assert OBS in widths and OBS + 2 in widths_id and OBS + 2 not in widths


def test_the_id_switch_is_part_of_the_identity_and_type_checked():
    plain = make_run_config("mappo")
    assert plain.train.actor_agent_id  # the default since the second calibration
    assert make_run_config("mappo", train={"actor_agent_id": False}).config_hash() != (
        plain.config_hash()
    )
    with pytest.raises(ConfigError, match="train.actor_agent_id"):
        make_run_config("mappo", train={"actor_agent_id": 1})
