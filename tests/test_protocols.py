"""The validation and test evaluation protocols (issue 30 item 5, docs/evaluation.md
"Protocols"): disjoint episode streams, part of the config hash, range-checked."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import hashlib
from pathlib import Path

import jax
import numpy as np
import pytest
from entrypoint import SMOKE_GRID, TASRP, run_tasrp

from tasrp.config import VALIDATION_SCENARIOS, ConfigError, make_run_config
from tasrp.training.evaluate import VALIDATION_STREAM, ScenarioEvaluator, round_keys

ROUNDS, INSTANCES = 2, 64


def protocol_config(protocol: str):
    return make_run_config(
        "mappo", eval={"protocol": protocol, "rounds": ROUNDS, "instances": INSTANCES}
    )


def test_validation_keys_fold_the_stream_into_the_seed_and_test_keys_are_unchanged():
    seed = 2026_1214
    for index, scenario in enumerate(VALIDATION_SCENARIOS):
        test_base = jax.random.fold_in(jax.random.PRNGKey(seed), index)
        stream = jax.random.fold_in(jax.random.PRNGKey(seed), VALIDATION_STREAM)
        validation_base = jax.random.fold_in(stream, index)
        for base, protocol in ((test_base, "test"), (validation_base, "validation")):
            expected = np.stack([np.asarray(jax.random.fold_in(base, r)) for r in range(3)])
            np.testing.assert_array_equal(
                np.asarray(round_keys(seed, scenario, 3, protocol)), expected
            )


def _instance_keys(protocol: str) -> set[tuple[int, int]]:
    keys = set()
    for scenario in VALIDATION_SCENARIOS:
        for key in round_keys(2026_1214, scenario, ROUNDS, protocol):
            keys |= {tuple(int(v) for v in k) for k in jax.random.split(key, 512)}
    return keys


def test_the_two_protocols_share_no_episode_key():
    test, validation = _instance_keys("test"), _instance_keys("validation")
    assert len(test) == len(validation) == 3 * ROUNDS * 512
    assert not test & validation


def _rows(array: np.ndarray) -> set[bytes]:
    return {row.tobytes() for row in np.asarray(array).reshape(array.shape[0], -1)}


@pytest.mark.parametrize("scenario", VALIDATION_SCENARIOS)
def test_validation_and_test_draw_disjoint_layouts_starts_and_target_speeds(scenario):
    states = {
        protocol: ScenarioEvaluator(protocol_config(protocol), None).initial_states(scenario)
        for protocol in ("test", "validation")
    }
    for field in ("obstacles", "uav_pos", "target_pos", "target_speed"):
        test = np.asarray(states["test"].info[field])
        validation = np.asarray(states["validation"].info[field])
        assert test.shape[0] == validation.shape[0] == ROUNDS * INSTANCES
        # Every instance of a protocol is distinct, and none reappears in the other.
        assert len(_rows(test)) == ROUNDS * INSTANCES, field
        assert not _rows(test) & _rows(validation), field


def test_the_protocol_is_part_of_the_config_hash_and_range_checked():
    test, validation = protocol_config("test"), protocol_config("validation")
    assert make_run_config("mappo").eval.protocol == "test"
    assert test.config_hash() != validation.config_hash()
    with pytest.raises(ConfigError) as err:
        protocol_config("holdout")
    assert err.value.key == "eval.protocol"
    assert "'validation'" in str(err.value)


@pytest.mark.slow
@pytest.mark.skipif(not TASRP.exists(), reason="run `.venv/bin/pip install -e . --no-deps`")
def test_an_unknown_protocol_exits_2_naming_the_key_and_leaves_the_database_alone(tmp_path):
    smoke = SMOKE_GRID.read_text()
    (tmp_path / "smoke.yaml").write_text(smoke)
    queued = run_tasrp("run", "smoke.yaml", "--db", "results.db", "--queue-only", cwd=tmp_path)
    assert queued.returncode == 0, queued.stderr
    database: Path = tmp_path / "results.db"
    before = hashlib.sha256(database.read_bytes()).hexdigest()
    bad = tmp_path / "bad.yaml"
    bad.write_text(smoke.replace("rounds: 2", "rounds: 2\n  protocol: holdout"))
    done = run_tasrp("run", str(bad), "--db", "results.db", cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    message = done.stderr.strip().splitlines()[-1]
    assert message.startswith(f"tasrp: {bad}: key `eval.protocol`"), message
    assert hashlib.sha256(database.read_bytes()).hexdigest() == before
