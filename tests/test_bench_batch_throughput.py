"""bench/batch_throughput.py measures the batches the paper grids make: its members are the
grids' own distinct runs of one batch key, ordered so that a batch of k mixes the variants."""

import argparse
from pathlib import Path

import pytest

from bench.batch_throughput import family_members, parse_family
from tasrp.config import batch_key

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_the_tasrp_family_is_the_21_runs_of_the_paper_grids_seed_major():
    members = family_members("tasrp", EXPERIMENTS, None)
    assert len(members) == 21
    assert len({config.config_hash() for config in members}) == 21
    assert len({batch_key(config) for config in members}) == 1
    assert [config.seed for config in members] == [0] * 7 + [1] * 7 + [2] * 7
    first_seed = {(config.algorithm, config.noise) for config in members[:7]}
    assert ("tasrp", "noisy") in first_seed and ("tasrp-no-gate-no-cost", "clean") in first_seed
    assert {config.train.num_envs for config in members} == {1024}


def test_mappo_has_its_clean_and_noisy_runs_and_envs_can_be_changed():
    members = family_members("mappo", EXPERIMENTS, 64)
    assert sorted((c.noise, c.seed) for c in members) == [
        (noise, seed) for noise in ("clean", "noisy") for seed in (0, 1, 2)
    ]
    assert {config.train.num_envs for config in members} == {64}


@pytest.mark.parametrize("text", ["tasrp", "tasrp:", "tasrp:0,4", ":4", "tasrp:four"])
def test_a_bad_family_is_refused(text):
    with pytest.raises(argparse.ArgumentTypeError):
        parse_family(text)


def test_a_family_parses_to_sorted_distinct_sizes():
    assert parse_family("tasrp:16,1,4,4") == ("tasrp", [1, 4, 16])
