"""Environment parameters (paper Table 3, SPEC §3) as one frozen, hashable dataclass."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

SCENARIOS = ("mixed", "random", "blocking", "gate")
NOISE_MODES = ("clean", "noisy")
# Whose approach the team progress term pays (tasrp.env.reward.team_progress).
TEAM_PROGRESS_MEASURES = ("nearest", "mean")


@dataclass(frozen=True)
class EnvParams:
    """Every number of the pursuit environment; SI units.

    `scenario` selects the layout distribution: `mixed` draws the blocking and gate rules
    independently with `p_blocking` / `p_gate` (training, section 5.1.1); `random`,
    `blocking`, `gate` force validation scenarios 1, 2, 3.
    """

    scenario: str = "mixed"
    noise: str = "clean"

    # Arena (Eq. 1): vertical cylinder around the z axis.
    arena_radius: float = 3.0
    z_min: float = 0.3
    z_max: float = 3.0
    gravity: float = 9.81

    # Quadrotor (Crazyflie scale) and the command map of Eq. 2.
    mass: float = 0.027
    inertia: tuple[float, float, float] = (2.3951e-5, 2.3951e-5, 3.2347e-5)
    uav_radius: float = 0.05
    thrust_to_weight: float = 1.9  # lambda_T
    thrust_scale: float = 0.75  # alpha_T
    torque_scale: float = 0.01  # k_M, N m

    # Physics bound on each UAV's |omega_b| (rad/s), applied after every physics step as
    # the paper's simulator (PhysX) clamps rigid-body angular speed; docs/environment.md.
    max_body_rate: float = 100.0

    # Timing.
    physics_dt: float = 0.01
    physics_steps_per_action: int = 2
    episode_actions: int = 1000

    # Obstacles: vertical cylinders standing on the floor.
    max_obstacles: int = 5
    min_active_obstacles: int = 4
    max_active_obstacles: int = 5
    obstacle_radius_range: tuple[float, float] = (0.22, 0.36)
    obstacle_height: float = 2.8
    obstacle_center_max_radius: float = 2.4
    obstacle_min_surface_gap: float = 0.35
    obstacle_start_clearance: float = 0.5
    placement_candidates: int = 64

    # Layout rules (section 5.1.1).
    p_blocking: float = 0.85
    p_gate: float = 0.55
    blocking_fraction_range: tuple[float, float] = (0.35, 0.65)
    blocking_max_lateral: float = 0.15
    p_two_blockers: float = 0.5
    gate_gap_range: tuple[float, float] = (0.45, 0.70)
    gate_fraction_range: tuple[float, float] = (0.1, 0.9)
    gate_uav_start_clearance: float = 1.0  # m, gate surfaces from each UAV start

    # Starts.
    uav_start_xy_range: tuple[float, float] = (-1.5, -0.5)
    uav_start_z_range: tuple[float, float] = (0.5, 2.0)
    uav_start_min_separation: float = 0.4
    target_start_xy_range: tuple[float, float] = (0.8, 1.6)
    target_start_z_range: tuple[float, float] = (1.5, 2.0)
    target_speed_range: tuple[float, float] = (0.97, 1.36)

    # Target motion (kinematic).
    target_waypoint_radius: float = 2.4
    target_waypoint_z_range: tuple[float, float] = (0.8, 2.5)
    target_waypoint_reached: float = 0.3
    target_obstacle_avoid: float = 0.6
    target_boundary_avoid: float = 0.5
    target_pursuer_avoid: float = 1.0
    target_max_turn_rate: float = 3.0
    target_radius: float = 0.05

    # Capture, teammate safety.
    capture_radius: float = 0.25  # r_c, Eq. 10
    teammate_safe_distance: float = 0.20  # d_min (reward's separation term and cost)
    teammate_collision_distance: float = 0.10  # d_col (termination)

    # Team reward and safety cost (tasrp.env.reward; the paper gives no formula, SPEC §3, §4).
    # Part of the run config, so a calibrated choice changes the run's identity.
    reward_progress: float = 5.0  # per m the team's target distance closes
    team_progress_measure: str = "nearest"  # the nearest pursuer's distance, or both UAVs' mean
    reward_proximity: float = 0.02
    reward_proximity_length: float = 0.5  # m
    reward_capture: float = 0.2  # per action while either UAV is within r_c
    reward_separation: float = 0.5  # at contact; linear from 0 at d_min (0.25 at d_col)
    reward_crash: float = 5.0
    failure_forfeits_progress: bool = False  # a failure takes back the episode's progress term
    reward_body_rate: float = 2e-4  # per (rad/s)^2
    reward_thrust: float = 0.01  # per (u_T - u_hover)^2
    cost_obstacle_distance: float = 0.3  # m: obstacle surface closer than this costs
    cost_boundary_margin: float = 0.2  # m: boundary margin below this costs
    cost_shaping_weight: float = 1.0  # w: a whole episode at shaped intrusion s costs w s

    # Observation scaling (positions scaled then clipped to [-1, 1], Eq. 4).
    obs_position_scale: float = 6.0  # m: the arena diameter
    obs_velocity_scale: float = 4.0  # m/s
    obs_angvel_scale: float = 10.0  # rad/s
    obs_margin_scale: float = 3.0  # m: boundary margin normaliser (R_env)

    # Noisy setting (section 5.1.4), physical units before scaling.
    noise_position_std: float = 0.05
    noise_velocity_std: float = 0.03
    noise_angvel_std: float = 0.02
    noise_boundary_std: float = 0.03  # on the normalised boundary features

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got {self.scenario!r}")
        if self.noise not in NOISE_MODES:
            raise ValueError(f"noise must be one of {NOISE_MODES}, got {self.noise!r}")
        if not 0 <= self.min_active_obstacles <= self.max_active_obstacles <= self.max_obstacles:
            raise ValueError(
                "need 0 <= min_active_obstacles <= max_active_obstacles <= max_obstacles, got "
                f"{self.min_active_obstacles}, {self.max_active_obstacles}, {self.max_obstacles}"
            )
        if self.episode_actions <= 0 or self.physics_steps_per_action <= 0:
            raise ValueError("episode_actions and physics_steps_per_action must be positive")

    @property
    def action_dt(self) -> float:
        """Seconds per action (0.02 s: 50 Hz control)."""
        return self.physics_dt * self.physics_steps_per_action

    @property
    def hover_command(self) -> float:
        """u_T that makes T = m g under Eq. 2: (2 / lambda_T - 1) / alpha_T (about 0.070)."""
        return (2.0 / self.thrust_to_weight - 1.0) / self.thrust_scale

    @property
    def arena_center(self) -> tuple[float, float, float]:
        """Centre point c of the arena (0, 0, (z_min + z_max) / 2)."""
        return (0.0, 0.0, 0.5 * (self.z_min + self.z_max))

    def replace(self, **changes: Any) -> EnvParams:
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))
