"""Kinematic target motion (SPEC §3).

The target flies at a constant speed (drawn per episode) towards a random waypoint inside
the arena and draws a new one on arrival. Its heading turns at most `target_max_turn_rate`
towards a desired direction that adds repulsion from obstacle surfaces closer than 0.6 m,
from the arena boundary and from pursuers closer than 1.0 m. A final projection keeps it
outside every obstacle and inside the arena, whatever the steering did. All randomness
comes from the key passed in, so the motion is deterministic given the episode key.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from tasrp.env.params import EnvParams

_EPS = 1e-6
_WAYPOINT_CANDIDATES = 8


class TargetState(NamedTuple):
    pos: Array  # [3]
    vel: Array  # [3]
    speed: Array  # []
    waypoint: Array  # [3]


def _unit(v: Array) -> Array:
    return v / (jnp.linalg.norm(v, axis=-1, keepdims=True) + _EPS)


def sample_waypoint(key: Array, obstacles: Array, params: EnvParams) -> Array:
    """A waypoint [3] uniform in the waypoint disk and height band, clear of obstacles."""
    kr, ka, kz = jax.random.split(key, 3)
    n = _WAYPOINT_CANDIDATES
    rad = params.target_waypoint_radius * jnp.sqrt(jax.random.uniform(kr, (n,)))
    ang = jax.random.uniform(ka, (n,), maxval=2 * jnp.pi)
    z = jax.random.uniform(
        kz, (n,), minval=params.target_waypoint_z_range[0], maxval=params.target_waypoint_z_range[1]
    )
    points = jnp.stack([rad * jnp.cos(ang), rad * jnp.sin(ang), z], axis=-1)
    surface = (
        jnp.linalg.norm(points[:, None, :2] - obstacles[None, :, :2], axis=-1)
        - obstacles[None, :, 2]
    )
    clear = jnp.where(obstacles[None, :, 4] > 0, surface > params.target_obstacle_avoid, True).all(
        -1
    )
    return points[jnp.argmax(clear)]


def init_target(
    key: Array, pos: Array, speed: Array, obstacles: Array, params: EnvParams
) -> TargetState:
    waypoint = sample_waypoint(key, obstacles, params)
    vel = speed * _unit(waypoint - pos)
    return TargetState(pos=pos, vel=vel, speed=speed, waypoint=waypoint)


def desired_direction(
    target: TargetState, obstacles: Array, pursuers: Array, params: EnvParams
) -> Array:
    """Unit [3]: towards the waypoint plus repulsion from obstacles, boundary and pursuers."""
    pos = target.pos
    goal = _unit(target.waypoint - pos)
    # Obstacles: horizontal push, growing linearly inside the avoidance distance.
    offset = pos[None, :2] - obstacles[:, :2]
    surface = jnp.linalg.norm(offset, axis=-1) - obstacles[:, 2] - params.target_radius
    closeness = jnp.clip(1.0 - surface / params.target_obstacle_avoid, 0.0, 1.0)
    closeness = (
        closeness * (obstacles[:, 4] > 0) * (pos[2] <= obstacles[:, 3] + params.target_radius)
    )
    push_obs = jnp.sum(closeness[:, None] * _unit(offset), axis=0)
    push_obs = jnp.concatenate([push_obs, jnp.zeros(1)])
    # Boundary: radial margin and the two altitude margins.
    radial = params.arena_radius - jnp.linalg.norm(pos[:2])
    radial_push = jnp.clip(1.0 - radial / params.target_boundary_avoid, 0.0, 1.0)
    inward = jnp.concatenate([-_unit(pos[:2]), jnp.zeros(1)])
    low = jnp.clip(1.0 - (pos[2] - params.z_min) / params.target_boundary_avoid, 0.0, 1.0)
    high = jnp.clip(1.0 - (params.z_max - pos[2]) / params.target_boundary_avoid, 0.0, 1.0)
    push_bnd = radial_push * inward + jnp.array([0.0, 0.0, 1.0]) * (low - high)
    # Pursuers: flee from any closer than the avoidance distance.
    away = pos[None] - pursuers
    dist = jnp.linalg.norm(away, axis=-1)
    fear = jnp.clip(1.0 - dist / params.target_pursuer_avoid, 0.0, 1.0)
    push_pur = jnp.sum(fear[:, None] * _unit(away), axis=0)
    return _unit(goal + 2.0 * push_obs + 2.0 * push_bnd + 1.5 * push_pur)


def turn_towards(heading: Array, desired: Array, max_angle: float) -> Array:
    """Rotate unit `heading` [3] towards unit `desired` [3] by at most `max_angle` rad."""
    cos = jnp.clip(jnp.dot(heading, desired), -1.0, 1.0)
    angle = jnp.arccos(cos)
    ortho = desired - cos * heading
    # Antiparallel: any horizontal perpendicular will do.
    fallback = _unit(jnp.array([-heading[1], heading[0], 0.0]) + jnp.array([_EPS, 0.0, 0.0]))
    ortho = jnp.where(jnp.linalg.norm(ortho) > 1e-4, _unit(ortho), fallback)
    step = jnp.minimum(angle, max_angle)
    return _unit(jnp.cos(step) * heading + jnp.sin(step) * ortho)


def keep_feasible(pos: Array, obstacles: Array, params: EnvParams) -> Array:
    """Project pos [3] out of every active obstacle and into the arena (with a 5 cm margin)."""
    margin = params.target_radius
    offset = pos[None, :2] - obstacles[:, :2]
    dist = jnp.linalg.norm(offset, axis=-1)
    limit = obstacles[:, 2] + margin + 0.01
    inside = (obstacles[:, 4] > 0) & (dist < limit) & (pos[2] <= obstacles[:, 3] + margin)
    pushed = obstacles[:, :2] + _unit(offset) * limit[:, None]
    # Obstacles are >= 0.35 m apart, so at most one can contain the target.
    xy = jnp.where(inside.any(), pushed[jnp.argmax(inside)], pos[:2])
    r = jnp.linalg.norm(xy)
    r_max = params.arena_radius - margin
    xy = jnp.where(r > r_max, xy * r_max / (r + _EPS), xy)
    z = jnp.clip(pos[2], params.z_min + margin, params.z_max - margin)
    return jnp.concatenate([xy, z[None]])


def step_target(
    key: Array, target: TargetState, obstacles: Array, pursuers: Array, params: EnvParams
) -> TargetState:
    """Advance the target by one action period (params.action_dt)."""
    dt = params.action_dt
    heading = _unit(target.vel)
    desired = desired_direction(target, obstacles, pursuers, params)
    heading = turn_towards(heading, desired, params.target_max_turn_rate * dt)
    new_pos = keep_feasible(target.pos + target.speed * heading * dt, obstacles, params)
    vel = (new_pos - target.pos) / dt
    reached = jnp.linalg.norm(target.waypoint - new_pos) < params.target_waypoint_reached
    waypoint = jnp.where(reached, sample_waypoint(key, obstacles, params), target.waypoint)
    # Keep a heading even if the projection stopped the target for a step.
    vel = jnp.where(jnp.linalg.norm(vel) > 1e-3, vel, target.speed * heading)
    return TargetState(pos=new_pos, vel=vel, speed=target.speed, waypoint=waypoint)
