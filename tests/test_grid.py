"""Grid specs: schema, expansion, run identity and the rejection of bad input."""

from __future__ import annotations

import json

import pytest
from entrypoint import ROOT, SMOKE_GRID

from tasrp.config import TrainConfig, config_from_json, make_run_config
from tasrp.env.params import EnvParams
from tasrp.platform.grid import (
    GridSpecError,
    expand,
    load_grid,
    parse_spec,
    spec_key,
)

EXPERIMENTS = ROOT / "experiments"

GOOD = """
name: tiny
base:
  train: {num_envs: 16, hidden_sizes: [32, 32]}
  env: {episode_actions: 50}
grid:
  algorithm: [mappo, tasrp]
  scenario: [mixed, gate]
  noise: [clean, noisy]
  seed: [0, 1, 2]
eval: {rounds: 2, instances: 8}
budget: {total_env_steps: 1152}
"""


def test_expansion_is_the_cartesian_product_in_axis_order():
    cells = expand(parse_spec(GOOD))
    assert len(cells) == 2 * 2 * 2 * 3
    assert [(c.algorithm, c.scenario, c.noise, c.seed) for c in cells[:4]] == [
        ("mappo", "mixed", "clean", 0),
        ("mappo", "mixed", "clean", 1),
        ("mappo", "mixed", "clean", 2),
        ("mappo", "mixed", "noisy", 0),
    ]
    assert len({c.config.config_hash() for c in cells}) == 24
    first = cells[0].config
    assert first.train.num_envs == 16 and first.train.hidden_sizes == (32, 32)
    assert first.train.total_env_steps == 1152 and first.env.episode_actions == 50
    assert (first.eval.rounds, first.eval.instances) == (2, 8)
    assert first.train.learning_rate == TrainConfig().learning_rate  # untouched default


def test_cell_config_equals_make_run_config_with_the_spec_values():
    cell = expand(parse_spec(GOOD))[-1]
    direct = make_run_config(
        "tasrp", "gate", "noisy", 2,
        env={"episode_actions": 50},
        train={"num_envs": 16, "hidden_sizes": [32, 32], "total_env_steps": 1152},
        eval={"rounds": 2, "instances": 8},
    )
    assert cell.config.config_hash() == direct.config_hash()


def test_stored_json_rebuilds_the_same_config():
    for cell in expand(parse_spec(GOOD)):
        text = cell.config.canonical_json()
        assert config_from_json(text) == cell.config


def test_config_json_from_another_schema_is_refused():
    text = expand(parse_spec(GOOD))[0].config.canonical_json()
    with pytest.raises(Exception, match="lr"):
        config_from_json(text.replace('"learning_rate"', '"lr"'))


def canonical(data: dict) -> str:
    """A config dict as RunConfig.canonical_json writes it."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"))


def test_a_recorded_config_from_before_the_added_fields_is_read_with_their_old_values():
    config = make_run_config("mappo", train={"actor_agent_id": False})  # as recorded runs did
    data = json.loads(config.canonical_json())
    del data["env"]["failure_forfeits_progress"], data["train"]["actor_agent_id"]
    older = canonical(data)
    # Training refuses it (its identity would change); reading a finished run does not.
    with pytest.raises(ValueError, match="round-trip"):
        config_from_json(older)
    assert config_from_json(older, recorded=True) == config
    # Only the listed fields may be absent.
    del data["train"]["value_coef"]
    with pytest.raises(ValueError, match="round-trip"):
        config_from_json(canonical(data), recorded=True)
    switched = json.loads(make_run_config("mappo", env={"failure_forfeits_progress": True},
                                          train={"actor_agent_id": False}).canonical_json())
    del switched["train"]["actor_agent_id"]
    assert config_from_json(canonical(switched), recorded=True).env.failure_forfeits_progress
    # A recorded run without the field is read as it ran, not with today's default (id on).
    assert make_run_config("mappo").train.actor_agent_id
    assert not config_from_json(older, recorded=True).train.actor_agent_id


@pytest.mark.parametrize(
    ("name", "cells", "algorithms", "noises", "seeds"),
    [
        ("smoke", 2, ["mappo", "tasrp"], ["clean"], [0]),
        ("quickstart", 2, ["tasrp", "mappo"], ["clean"], [0]),
        ("paper-main", 15, ["mappo", "happo", "hatrpo", "macpo", "tasrp"], ["clean"], [0, 1, 2]),
        ("paper-noise", 18, ["tasrp", "mappo", "happo"], ["clean", "noisy"], [0, 1, 2]),
        ("paper-ablation", 18, None, ["clean"], [0, 1, 2]),
    ],
)
def test_shipped_grids_load(name, cells, algorithms, noises, seeds):
    grid = load_grid(EXPERIMENTS / f"{name}.yaml")
    assert grid.name == name and len(grid.cells) == cells
    if algorithms is not None:
        assert grid.spec.grid.algorithm == algorithms
    assert grid.spec.grid.noise == noises and grid.spec.grid.seed == seeds
    assert grid.spec.grid.scenario == ["mixed"]


def test_paper_grids_use_table5_budget_and_protocol():
    for name in ("paper-main", "paper-noise", "paper-ablation"):
        for cell in load_grid(EXPERIMENTS / f"{name}.yaml").cells:
            assert cell.config.train == TrainConfig()  # Table 5, 409,600,000 transitions
            assert (cell.config.eval.rounds, cell.config.eval.instances) == (10, 512)
            assert cell.config.eval.scenarios == ("random", "blocking", "gate")
            assert cell.config.env.cost_shaping_weight == EnvParams().cost_shaping_weight


def test_ablation_grid_sets_the_flags_of_each_name():
    cells = load_grid(EXPERIMENTS / "paper-ablation.yaml").cells
    flags = {c.algorithm: c.config.tasrp for c in cells if c.seed == 0}
    assert sorted(flags) == sorted(
        ["tasrp", "tasrp-no-teacher", "tasrp-no-gate", "tasrp-no-residual", "tasrp-no-cost",
         "tasrp-no-gate-no-cost"]
    )
    assert not flags["tasrp-no-residual"].use_residual
    assert not flags["tasrp-no-residual"].use_teacher
    assert not flags["tasrp-no-gate-no-cost"].use_cost
    assert not flags["tasrp-no-gate-no-cost"].use_explicit_risk
    assert flags["tasrp"].use_cost and flags["tasrp"].use_teacher


def test_paper_grids_share_their_common_runs():
    hashes = {
        name: {c.config.config_hash() for c in load_grid(EXPERIMENTS / f"{name}.yaml").cells}
        for name in ("paper-main", "paper-noise", "paper-ablation")
    }
    # tasrp, mappo, happo x clean x 3 seeds; tasrp x 3 seeds.
    assert len(hashes["paper-main"] & hashes["paper-noise"]) == 9
    assert len(hashes["paper-main"] & hashes["paper-ablation"]) == 3
    (first,) = load_grid(EXPERIMENTS / "paper-tasrp-seed0.yaml").cells
    assert first.config.config_hash() in hashes["paper-main"]


def test_smoke_budget_is_three_iterations():
    config = load_grid(SMOKE_GRID).cells[0].config
    assert config.train.steps_per_iteration == 16 * 24
    assert config.train.num_iterations == 3


def _error(text: str) -> GridSpecError:
    with pytest.raises(GridSpecError) as info:
        expand(parse_spec(text, "spec.yaml"), "spec.yaml")
    return info.value


@pytest.mark.parametrize(
    ("old", "new", "key", "allowed_part"),
    [
        ("name: tiny", "name: tiny\ncolour: red", "colour", "'budget'"),
        ("seed: [0, 1, 2]", "seed: [0, 1, 2]\n  layout: [a]", "grid.layout", "'noise'"),
        ("algorithm: [mappo, tasrp]", "algorithm: [mappo, ppo]", "grid.algorithm[1]", "'happo'"),
        ("scenario: [mixed, gate]", "scenario: [mixed, maze]", "grid.scenario[1]", "'blocking'"),
        ("noise: [clean, noisy]", "noise: [foggy]", "grid.noise[0]", "'noisy'"),
        ("seed: [0, 1, 2]", "seed: [0, 1, 1]", "grid.seed", "repeated: 1"),
        ("algorithm: [mappo, tasrp]", "algorithm: [tasrp, tasrp]", "grid.algorithm", "repeated"),
        ("seed: [0, 1, 2]", "seed: [0, '1']", "grid.seed[1]", "integer"),
        ("seed: [0, 1, 2]", "seed: [-1]", "grid.seed", "[0, 2**31)"),
        ("seed: [0, 1, 2]", "seed: []", "grid.seed", "at least 1"),
        ("{total_env_steps: 1152}", "{total_env_steps: -10}", "budget.total_env_steps", "[1, "),
        ("{total_env_steps: 1152}", "{total_env_steps: 1000000000000000}",
         "budget.total_env_steps", "100000000000"),
        ("{total_env_steps: 1152}", "{total_env_steps: 100}", "budget.total_env_steps", "384"),
        ("{total_env_steps: 1152}", "{total_env_steps: 1.5e+3}", "budget.total_env_steps",
         "integer"),
        ("{total_env_steps: 1152}", "{steps: 1152}", "budget.steps", "'total_env_steps'"),
        ("num_envs: 16,", "num_envs: sixteen,", "base.train.num_envs", "integer"),
        ("num_envs: 16,", "num_envs: 16, total_env_steps: 5,", "base.train.total_env_steps",
         "budget.total_env_steps"),
        ("num_envs: 16,", "num_envs: 16, lr: 0.1,", "base.train.lr", "learning_rate"),
        ("env: {episode_actions: 50}", "env: {episode_actions: 200000}",
         "base.env.episode_actions", "[1, 100000]"),
        ("env: {episode_actions: 50}", "env: {episode_actions: 0}", "base.env", "episode_actions"),
        ("env: {episode_actions: 50}", "env: {noise: noisy}", "base.env.noise", "grid axis"),
        ("env: {episode_actions: 50}", "eval: {rounds: 3}", "base.eval", "'trust_region'"),
        ("eval: {rounds: 2, instances: 8}", "eval: {rounds: 2, episodes: 8}", "eval.episodes",
         "instances"),
        ("eval: {rounds: 2, instances: 8}", "eval: {rounds: 0}", "eval.rounds", "[1, "),
        ("eval: {rounds: 2, instances: 8}", "eval: {scenarios: [random, maze]}", "eval.scenarios",
         "'gate'"),
        ("name: tiny", "name: 'a b'", "name", "letters"),
        ("name: tiny\n", "", "name", "required"),
        ("env: {episode_actions: 50}", "tasrp: {use_cost: false}", "base.tasrp.use_cost",
         "flags follow the name"),
    ],
)
def test_bad_specs_name_file_key_value_and_allowed(old, new, key, allowed_part):
    assert old in GOOD
    error = _error(GOOD.replace(old, new, 1))
    assert error.key == key, str(error)
    assert allowed_part in error.allowed, str(error)
    message = str(error)
    assert message.startswith("spec.yaml: ") and f"`{key}`" in message


def test_yaml_syntax_error_gives_the_position():
    error = _error("name: x\ngrid: [1\n")
    assert error.key == "(yaml)" and "line" in str(error.value)


def test_non_mapping_top_level_is_rejected():
    assert _error("- a\n- b\n").key == "(top level)"


def test_unreadable_file_is_reported(tmp_path):
    with pytest.raises(GridSpecError) as info:
        load_grid(tmp_path / "missing.yaml")
    assert info.value.key == "(file)" and "No such file" in info.value.allowed
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(GridSpecError, match="UTF-8"):
        load_grid(binary)


def test_yaml_tags_are_not_executed():
    error = _error("name: !!python/object/apply:os.system ['echo hi']\n")
    assert error.key == "(yaml)"


@pytest.mark.parametrize(
    ("config_key", "where"),
    [
        ("algorithm", "grid.algorithm"),
        ("seed", "grid.seed"),
        ("train.total_env_steps", "budget.total_env_steps"),
        ("train.num_envs", "base.train.num_envs"),
        ("eval.rounds", "eval.rounds"),
        ("tasrp", "base.tasrp"),
    ],
)
def test_spec_key_maps_config_fields_to_spec_keys(config_key, where):
    assert spec_key(config_key) == where
