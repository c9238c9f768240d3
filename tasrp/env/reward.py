"""Task reward, safety cost and termination flags (section 3.4, SPEC §3 and §4).

The paper gives no reward formula; this one is the project's documented choice
(docs/environment.md), identical for every algorithm. The task is cooperative: success is
Capture(t) = exists i with D_i <= r_c (Eq. 10), so the task terms measure the pair through
its nearest pursuer, D_team = min_i D_i, and are paid to both UAVs (HARL's shared reward):

    r_i = k_prog (D_team,t - D_team,t+1)           team progress towards the target [m]
                                                   (D_team = mean_i D_i with "mean" progress)
        + k_prox exp(-D_team,t+1 / l_prox)         team proximity
        + k_cap 1(D_team,t+1 <= r_c)               capture bonus while either UAV is within r_c
        - k_sep (1 - d_12 / d_min)_+               separation penalty below d_min, to both
        - k_crash 1(failure)                       crash penalty, to both
        - k_rate |omega_i|^2 - k_thrust (u_T,i - u_hover)^2     per agent

A second UAV inside r_c adds nothing, so the pair is not paid for stacking on the target.

The cost (Eq. 37's input) is c_t = 1(failure) + (w / N) s_t with N = episode_actions and
s_t in [0, 1) the largest of the obstacle-surface, boundary-margin and teammate-distance
intrusions, each linear from 0 at its threshold to 1 at contact: an episode's undiscounted
cost is 1(failed) + w x (mean shaped intrusion over N steps), in [0, 1 + w), on the scale of
the budget C. TASRP adds Eq. 38's blocking-improvement reward itself. Every weight is an
EnvParams field (`reward_*`, `cost_*`), so it is part of a run's config.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from tasrp.env.geometry import boundary_margin, obstacle_surface_distance
from tasrp.env.params import EnvParams


class StepEvents(NamedTuple):
    """Per-step booleans (section 3.4)."""

    crash_obstacle: Array  # [] any UAV inside an active cylinder
    crash_boundary: Array  # [] any UAV left the arena
    collision_uav: Array  # [] |p1 - p2| < d_col
    captured: Array  # [] any UAV within r_c of the target
    uav_crash_obstacle: Array  # [2]
    uav_crash_boundary: Array  # [2]

    @property
    def failure(self) -> Array:
        return self.crash_obstacle | self.crash_boundary | self.collision_uav


def obstacle_distances(uav_pos: Array, obstacles: Array, params: EnvParams) -> tuple[Array, Array]:
    """uav_pos [2, 3], obstacles [M, 5] -> surface distances [2, M] and height overlap [2, M]."""
    rel = obstacles[None, :, :2] - uav_pos[:, None, :2]
    surface = obstacle_surface_distance(rel, obstacles[None, :, 2], params.uav_radius)
    overlap = (uav_pos[:, None, 2] <= obstacles[None, :, 3]) & (obstacles[None, :, 4] > 0)
    return surface, overlap


def _intrusion(distance: Array, threshold: float) -> Array:
    """(1 - distance / threshold)_+: 0 at the threshold and beyond, 1 at contact."""
    return jnp.maximum(1.0 - distance / threshold, 0.0)


def teammate_distance(uav_pos: Array) -> Array:
    """uav_pos [2, 3] -> [] |p_1 - p_2| (m)."""
    return jnp.linalg.norm(uav_pos[0] - uav_pos[1])


def step_events(
    uav_pos: Array, target_pos: Array, obstacles: Array, params: EnvParams
) -> StepEvents:
    """Crash, collision and capture flags for positions after a step."""
    surface, overlap = obstacle_distances(uav_pos, obstacles, params)
    uav_obstacle = ((surface < 0) & overlap).any(-1)
    radial = jnp.linalg.norm(uav_pos[:, :2], axis=-1)
    uav_boundary = (
        (radial > params.arena_radius)
        | (uav_pos[:, 2] < params.z_min)
        | (uav_pos[:, 2] > params.z_max)
    )
    collision = teammate_distance(uav_pos) < params.teammate_collision_distance
    captured = jnp.linalg.norm(uav_pos - target_pos[None], axis=-1) <= params.capture_radius
    return StepEvents(
        crash_obstacle=uav_obstacle.any(),
        crash_boundary=uav_boundary.any(),
        collision_uav=collision,
        captured=captured.any(),
        uav_crash_obstacle=uav_obstacle,
        uav_crash_boundary=uav_boundary,
    )


def safety_cost(uav_pos: Array, obstacles: Array, failure: Array, params: EnvParams) -> Array:
    """Per-agent cost [2]: 1(failure) + (w / N) x the largest shaped intrusion in [0, 1).

    w = cost_shaping_weight, N = episode_actions: a full episode at intrusion s costs w s.
    """
    surface, overlap = obstacle_distances(uav_pos, obstacles, params)
    near_obstacle = jnp.where(overlap, surface, jnp.inf).min(-1)
    obstacle_term = _intrusion(near_obstacle, params.cost_obstacle_distance)
    margin = boundary_margin(uav_pos, params.arena_radius, params.z_min, params.z_max)
    boundary_term = _intrusion(margin, params.cost_boundary_margin)
    teammate_term = _intrusion(teammate_distance(uav_pos), params.teammate_safe_distance)
    shaped = jnp.minimum(
        jnp.maximum(jnp.maximum(obstacle_term, boundary_term), teammate_term), 0.999
    )
    per_step_weight = params.cost_shaping_weight / params.episode_actions
    return failure.astype(jnp.float32) + per_step_weight * shaped


def team_progress(dist_before: Array, dist_after: Array, params: EnvParams) -> Array:
    """The team progress term []: reward_progress x how much the team's target distance
    closed over the step (dist_* [2], m). The team's distance is the nearer pursuer's
    (`team_progress_measure` "nearest", Eq. 10's capture by either UAV) or the mean of both
    UAVs' ("mean": each UAV's own approach pays both, half as much)."""
    if params.team_progress_measure == "mean":
        return params.reward_progress * jnp.mean(dist_before - dist_after)
    if params.team_progress_measure == "nearest":
        return params.reward_progress * (dist_before.min() - dist_after.min())
    raise ValueError(f"unknown team_progress_measure {params.team_progress_measure!r}")


def task_reward(
    dist_before: Array,
    dist_after: Array,
    teammate_gap: Array,
    failure: Array,
    angvel: Array,
    thrust_command: Array,
    params: EnvParams,
    progress_so_far: Array,
) -> Array:
    """Per-agent reward [2]: the team terms, equal for both, plus each agent's own control
    penalties. dist_* [2] target distances (m) before / after the step, teammate_gap []
    |p_1 - p_2| after it (m), failure [], angvel [2, 3] body rates (rad/s), thrust_command [2]
    clipped u_T, progress_so_far [] the team progress paid earlier in the episode. With
    `failure_forfeits_progress` a failure step takes back all progress the episode was paid,
    this step's included: the progress term is then a potential difference whose potential
    is zero at the start and at a failure, so a dash that ends in a crash earns none."""
    progress = team_progress(dist_before, dist_after, params)
    forfeit = params.failure_forfeits_progress & failure
    progress = jnp.where(forfeit, -progress_so_far, progress)
    team_after = dist_after.min()
    proximity = params.reward_proximity * jnp.exp(-team_after / params.reward_proximity_length)
    capture = params.reward_capture * (team_after <= params.capture_radius).astype(jnp.float32)
    separation = params.reward_separation * _intrusion(teammate_gap, params.teammate_safe_distance)
    crash = params.reward_crash * failure.astype(jnp.float32)
    team = progress + proximity + capture - separation - crash
    rates = params.reward_body_rate * jnp.sum(angvel**2, axis=-1)
    thrust = params.reward_thrust * (thrust_command - params.hover_command) ** 2
    return team - rates - thrust
