"""scripts/failure_anatomy.py's description of recorded episodes, on planted steps whose
numbers follow by hand: a late obstacle crash by a UAV on the target, next to a cylinder
the target passes, and an early crash that the late-crash block leaves out.

PLANTED FIXTURE: positions and flags are made up; none of it is a result.
"""

from __future__ import annotations

import numpy as np
import pytest
from entrypoint import load_script

from tasrp.config import make_run_config

failure_anatomy = load_script("failure_anatomy")

T, B = 200, 2  # 4 s of 0.02 s actions, two episodes
LATE, EARLY = 149, 49  # episode 0 hits at 3.0 s, episode 1 at 1.0 s


def _planted_steps() -> dict[str, np.ndarray]:
    uav = np.zeros((T, B, 2, 3))
    uav[..., 2] = 1.0
    uav[:, :, 1, :2] = (-1.0, -1.0)  # UAV 1 stays far from everything
    uav[:100, 0, 0, 0] = 0.5  # UAV 0 of episode 0: 0.5 m from the target, then on it
    uav[100:, 0, 0, 0] = 1.0
    uav[:, 1, 0, :2] = (-1.2, 0.0)  # episode 1's UAV 0, off the target
    target = np.zeros((T, B, 3))
    target[..., 2] = 1.0
    target[100:, 0, 0] = 0.9  # episode 0's target moves next to the cylinder at step 100
    flags = {k: np.zeros((T, B), bool) for k in
             ("done", "crash_obstacle", "crash_boundary", "collision_uav")}
    for episode, step in ((0, LATE), (1, EARLY)):
        flags["done"][step:, episode] = True
        flags["crash_obstacle"][step, episode] = True
    # one active cylinder at x = 1.3 (radius 0.25), one inactive next to UAV 1
    obstacles = np.array([[1.3, 0.0, 0.25, 2.8, 1.0], [-1.0, -1.1, 0.3, 2.8, 0.0]])
    return {
        "uav": uav, "target": target, **flags,
        "start_uav": uav[0], "start_target": target[0],
        "start_obstacles": np.broadcast_to(obstacles, (B, *obstacles.shape)).copy(),
    }


def test_late_obstacle_crashes_name_the_uav_on_the_target_and_the_targets_clearance():
    numbers = failure_anatomy.describe(_planted_steps(), make_run_config("tasrp"))
    assert numbers["crash_obstacle"]["episodes"] == 2
    assert numbers["crash_obstacle"]["share_of_episodes_before_2s"] == pytest.approx(0.5)
    late = numbers["late_obstacle_crash_context"]
    assert late["episodes"] == 1  # the crash at 1.0 s is not a late one
    # UAV 0 (0.05 m from the cylinder's surface) hit, 0.1 m from the target, inside r_c = 0.25
    assert late["hitting_uav_to_target_m"]["p50"] == pytest.approx(0.1)
    assert late["share_hitting_uav_inside_capture_in_last_second"] == 1.0
    # the target 0.4 m from the axis: 0.15 m from the surface, within r_c of it
    assert late["target_clearance_at_crash_m"]["p50"] == pytest.approx(0.15)
    assert late["share_target_within_capture_radius_of_a_cylinder_at_crash"] == 1.0
    # 50 of the episode's 150 live steps (from step 100 to the crash) have the target there
    assert late["share_of_their_live_steps_target_within_capture_radius_of_a_cylinder"] == (
        pytest.approx(50 / 150)
    )


def test_no_late_crash_leaves_the_block_out():
    steps = _planted_steps()
    steps["crash_obstacle"][LATE, 0] = False
    steps["crash_boundary"][LATE, 0] = True
    assert "late_obstacle_crash_context" not in failure_anatomy.describe(
        steps, make_run_config("tasrp")
    )
