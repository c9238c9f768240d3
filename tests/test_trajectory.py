"""tasrp.trajectory: the one trajectory file format, its writer and its checked reader."""

import numpy as np
import pytest
from reportdb import write_trajectory

from tasrp.contract import file_sha256
from tasrp.trajectory import Trajectory, TrajectoryFileError, load_trajectory, save_trajectory


def test_a_saved_trajectory_loads_back_with_every_recorded_field(tmp_path):
    rng = np.random.default_rng(1)
    episode = Trajectory(
        scenario="gate",
        uav_pos=rng.normal(size=(4, 2, 3)).astype(np.float32),
        target_pos=rng.normal(size=(4, 3)).astype(np.float32),
        obstacles=rng.normal(size=(5, 5)).astype(np.float32),
        captured=True,
        outcome="boundary",
        action_dt=0.02,
        arena_radius=3.0,
        arena_height=2.5,
    )
    path = save_trajectory(tmp_path / "sub" / "trajectory-gate.npz", episode)
    assert sorted(p.name for p in path.parent.iterdir()) == ["trajectory-gate.npz"]
    loaded = load_trajectory(path, file_sha256(path))
    for name in ("uav_pos", "target_pos", "obstacles"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(episode, name))
    assert (loaded.scenario, loaded.captured, loaded.outcome) == ("gate", True, "boundary")
    assert (loaded.action_dt, loaded.arena_radius, loaded.arena_height) == (0.02, 3.0, 2.5)


def test_fields_left_none_are_not_written_and_load_back_as_none(tmp_path):
    episode = Trajectory(scenario="random", uav_pos=np.zeros((2, 2, 3)), target_pos=np.ones((2, 3)),
                         obstacles=np.zeros((5, 5)), outcome="truncated")
    path = save_trajectory(tmp_path / "t.npz", episode)
    with np.load(path, allow_pickle=False) as data:
        assert sorted(data.files) == ["format", "obstacles", "outcome", "scenario", "target", "uav"]
    loaded = load_trajectory(path)
    assert (loaded.outcome, loaded.captured, loaded.arena_radius) == ("truncated", None, None)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(TrajectoryFileError, match="none.npz: file not found"):
        load_trajectory(tmp_path / "none.npz")


def test_trajectory_files_are_checked_and_missing_keys_named(tmp_path):
    rng = np.random.default_rng(0)
    good = write_trajectory(tmp_path / "good.npz", "blocking", rng)
    assert load_trajectory(good, file_sha256(good)).scenario == "blocking"
    with pytest.raises(TrajectoryFileError, match="sha256 differs"):
        load_trajectory(good, "0" * 64)
    smaller = write_trajectory(tmp_path / "smaller.npz", "gate", rng,
                               recorded={"arena_radius": 2.5, "arena_height": 2.0,
                                         "outcome": "obstacle", "captured": False})
    episode = load_trajectory(smaller)
    assert (episode.arena_radius, episode.arena_height) == (2.5, 2.0)
    assert (episode.outcome, episode.captured) == ("obstacle", False)
    future = write_trajectory(tmp_path / "future.npz", "gate", rng,
                              recorded={"format": "tasrp-trajectory-v2"})
    with pytest.raises(TrajectoryFileError, match="format 'tasrp-trajectory-v2'"):
        load_trajectory(future)
    partial = tmp_path / "partial.npz"
    np.savez(partial, uav=np.zeros((3, 2, 3)), scenario=np.array("gate"))
    with pytest.raises(TrajectoryFileError, match=r"missing keys \['target', 'obstacles'\]"):
        load_trajectory(partial)
    misshapen = tmp_path / "misshapen.npz"
    np.savez(misshapen, uav=np.zeros((3, 3, 3)), target=np.zeros((4, 3)),
             obstacles=np.zeros((5, 4)), scenario=np.array("maze"))
    with pytest.raises(TrajectoryFileError) as err:
        load_trajectory(misshapen)
    for part in ("uav (3, 3, 3)", "obstacles (5, 4)", "lengths differ", "'maze'"):
        assert part in str(err.value)
