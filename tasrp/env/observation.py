"""Per-agent body-frame observations (Eqs. 4-9), the critics' global state (Eq. 3), noise.

The index map and scales are in `tasrp.env.layout_index`. `decode_observation` inverts
the scaling so the policy-side geometry (risk, teacher) works from the agent's own,
possibly noisy, observation in metres, keeping execution decentralised.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tasrp.env import layout_index as ix
from tasrp.env.frames import quat_to_matrix, world_to_body
from tasrp.env.geometry import boundary_margin
from tasrp.env.params import EnvParams


class PhysicalState(NamedTuple):
    """World-frame quantities the observation is built from."""

    uav_pos: Array  # [2, 3]
    uav_vel: Array  # [2, 3] world
    uav_quat: Array  # [2, 4] (w, x, y, z)
    uav_angvel: Array  # [2, 3] body
    target_pos: Array  # [3]
    target_vel: Array  # [3]
    obstacles: Array  # [M, 5] (x, y, radius, height, active)


class ObservationParts(NamedTuple):
    """One agent's observation channels in physical units, body frame; [..., ] leading dims."""

    self_vel: Array  # [..., 3] m/s
    self_angvel: Array  # [..., 3] rad/s
    gravity_dir: Array  # [..., 3] unit
    target_rel: Array  # [..., 3] m
    target_vel: Array  # [..., 3] m/s
    team_rel: Array  # [..., 3] m
    team_vel: Array  # [..., 3] m/s
    obstacle_rel: Array  # [..., M, 3] m, to the axis point at the UAV's height
    obstacle_radius: Array  # [..., M] m
    obstacle_height: Array  # [..., M] m
    obstacle_active: Array  # [..., M] 0/1
    center_rel: Array  # [..., 3] m
    margin: Array  # [...] m (Eq. 9)


def observation_parts(state: PhysicalState, params: EnvParams) -> ObservationParts:
    """Both agents' channels, each [2, ...], clean (Eqs. 5-9)."""
    rot = quat_to_matrix(state.uav_quat)  # [2, 3, 3]
    team = jnp.array([1, 0])
    obs_xy = state.obstacles[None, :, :2] - state.uav_pos[:, None, :2]  # [2, M, 2]
    obstacle_world = jnp.concatenate([obs_xy, jnp.zeros(obs_xy.shape[:-1] + (1,))], axis=-1)
    active = state.obstacles[:, 4]
    center = jnp.asarray(params.arena_center)
    return ObservationParts(
        self_vel=world_to_body(rot, state.uav_vel),
        self_angvel=state.uav_angvel,
        gravity_dir=world_to_body(rot, jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), (2, 3))),
        target_rel=world_to_body(rot, state.target_pos[None] - state.uav_pos),
        target_vel=world_to_body(rot, jnp.broadcast_to(state.target_vel, (2, 3))),
        team_rel=world_to_body(rot, state.uav_pos[team] - state.uav_pos),
        team_vel=world_to_body(rot, state.uav_vel[team]),
        obstacle_rel=world_to_body(rot, obstacle_world) * active[None, :, None],
        obstacle_radius=jnp.broadcast_to(state.obstacles[:, 2], (2, active.shape[0])),
        obstacle_height=jnp.broadcast_to(state.obstacles[:, 3], (2, active.shape[0])),
        obstacle_active=jnp.broadcast_to(active, (2, active.shape[0])),
        center_rel=world_to_body(rot, center[None] - state.uav_pos),
        margin=boundary_margin(state.uav_pos, params.arena_radius, params.z_min, params.z_max),
    )


def observation_noise_std(params: EnvParams) -> Array:
    """The noise stds [4] (position m, velocity m/s, angular velocity rad/s, normalised
    boundary features) of params' noise mode: zeros when clean (section 5.1.4, SPEC §3).

    A traced value of the env state (`info["noise_std"]`), so clean and noisy runs of one
    config train as one program (docs/training.md "Run batches")."""
    stds = (
        params.noise_position_std,
        params.noise_velocity_std,
        params.noise_angvel_std,
        params.noise_boundary_std,
    )
    scale = 1.0 if params.noise == "noisy" else 0.0
    return jnp.asarray(stds, jnp.float32) * scale


def add_noise(
    key: Array, parts: ObservationParts, params: EnvParams, std: Array | None = None
) -> ObservationParts:
    """Zero-mean Gaussian noise in physical units (section 5.1.4, SPEC §3).

    `std` [4] as `observation_noise_std` (default: params' noise stds, whatever the mode):
    relative positions 0.05 m, linear and relative velocities 0.03 m/s, angular velocity
    0.02 rad/s, boundary features 0.03 on their normalised value. Never on obstacle
    radius, height or flags, nor on inactive (zero-masked) obstacle slots. A zero std adds
    exactly nothing.
    """
    if std is None:
        std = observation_noise_std(params.replace(noise="noisy"))
    keys = jax.random.split(key, 8)

    def noise(k: Array, like: Array, scale: Array) -> Array:
        return scale * jax.random.normal(k, like.shape)

    pos_std, vel_std, angvel_std, boundary_std = std[0], std[1], std[2], std[3]
    active = parts.obstacle_active[..., None]
    return parts._replace(
        self_vel=parts.self_vel + noise(keys[0], parts.self_vel, vel_std),
        self_angvel=parts.self_angvel + noise(keys[1], parts.self_angvel, angvel_std),
        target_rel=parts.target_rel + noise(keys[2], parts.target_rel, pos_std),
        target_vel=parts.target_vel + noise(keys[3], parts.target_vel, vel_std),
        team_rel=parts.team_rel + noise(keys[4], parts.team_rel, pos_std),
        team_vel=parts.team_vel + noise(keys[5], parts.team_vel, vel_std),
        obstacle_rel=parts.obstacle_rel + active * noise(keys[6], parts.obstacle_rel, pos_std),
        center_rel=parts.center_rel
        + params.obs_position_scale
        * noise(jax.random.fold_in(keys[7], 0), parts.center_rel, boundary_std),
        margin=parts.margin
        + params.obs_margin_scale
        * noise(jax.random.fold_in(keys[7], 1), parts.margin, boundary_std),
    )


def encode_observation(parts: ObservationParts, params: EnvParams) -> Array:
    """Scale, clip to [-1, 1] and concatenate -> [..., 55] (layout in layout_index)."""
    pos, vel = params.obs_position_scale, params.obs_velocity_scale
    lead = parts.margin.shape
    obstacle = (
        jnp.concatenate(
            [
                jnp.clip(parts.obstacle_rel / pos, -1, 1),
                (parts.obstacle_radius / params.arena_radius)[..., None],
                (parts.obstacle_height / params.z_max)[..., None],
                parts.obstacle_active[..., None],
            ],
            axis=-1,
        )
        * parts.obstacle_active[..., None]
    )
    pieces = [
        jnp.clip(parts.self_vel / vel, -1, 1),
        jnp.clip(parts.self_angvel / params.obs_angvel_scale, -1, 1),
        parts.gravity_dir,
        jnp.clip(parts.target_rel / pos, -1, 1),
        jnp.clip(parts.target_vel / vel, -1, 1),
        jnp.clip(parts.team_rel / pos, -1, 1),
        jnp.clip(parts.team_vel / vel, -1, 1),
        obstacle.reshape(lead + (-1,)),
        jnp.clip(parts.center_rel / pos, -1, 1),
        jnp.clip(parts.margin / params.obs_margin_scale, -1, 1)[..., None],
    ]
    return jnp.concatenate(pieces, axis=-1)


def decode_observation(obs: Array, params: EnvParams) -> ObservationParts:
    """Inverse of `encode_observation` (up to clipping): obs [..., 55] -> physical parts."""
    pos, vel = params.obs_position_scale, params.obs_velocity_scale
    obstacles = obs[..., ix.OBSTACLES].reshape(obs.shape[:-1] + (-1, ix.OBSTACLE_FEATURES))
    return ObservationParts(
        self_vel=obs[..., ix.SELF_VEL] * vel,
        self_angvel=obs[..., ix.SELF_ANGVEL] * params.obs_angvel_scale,
        gravity_dir=obs[..., ix.SELF_GRAVITY],
        target_rel=obs[..., ix.TARGET_POS] * pos,
        target_vel=obs[..., ix.TARGET_VEL] * vel,
        team_rel=obs[..., ix.TEAM_POS] * pos,
        team_vel=obs[..., ix.TEAM_VEL] * vel,
        obstacle_rel=obstacles[..., :3] * pos,
        obstacle_radius=obstacles[..., 3] * params.arena_radius,
        obstacle_height=obstacles[..., 4] * params.z_max,
        obstacle_active=obstacles[..., 5],
        center_rel=obs[..., ix.CENTER_POS] * pos,
        margin=obs[..., ix.BOUNDARY_MARGIN] * params.obs_margin_scale,
    )


def global_state(state: PhysicalState, params: EnvParams) -> Array:
    """s_t of Eq. 3 for the centralised critics, world frame, scaled -> [57]."""
    pos, vel = params.obs_position_scale / 2, params.obs_velocity_scale
    uav = jnp.concatenate(
        [
            state.uav_pos / pos,
            state.uav_vel / vel,
            state.uav_quat,
            state.uav_angvel / params.obs_angvel_scale,
        ],
        axis=-1,
    ).reshape(-1)
    target = jnp.concatenate([state.target_pos / pos, state.target_vel / vel])
    obstacles = state.obstacles * jnp.array(
        [1 / pos, 1 / pos, 1 / params.arena_radius, 1 / params.z_max, 1.0]
    )
    return jnp.concatenate([uav, target, obstacles.reshape(-1)])
