"""Decode an agent's own observation back to metres for TASRP's risk, teacher and Eq. 38.

TASRP's explicit risk (Eq. 23), teacher (Eqs. 26-28) and blocking reward (Eq. 38) are functions
of the agent's own, possibly noisy, observation, so execution stays decentralised (SPEC §4). The
channels are undone with the EnvParams observation scales (see `tasrp.env.layout_index`).

An obstacle counts when it is active and the UAV is not above its top (the crash geometry of
section 3.4: horizontal contact with z <= h_m). The UAV's altitude is read from the observation
itself: with c_b the body-frame vector to the arena centre c and g_b the body-frame gravity
direction (world -z), c_b . g_b = p_z - c_z.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from tasrp.config import TasrpConfig
from tasrp.env import geometry
from tasrp.env import layout_index as idx
from tasrp.env.params import EnvParams

Array = jax.Array


class ObservationGeometry(NamedTuple):
    """Body-frame geometry of one agent's observation, physical units.

    obstacle_rel [..., M, 3] UAV -> obstacle axis point at the UAV's height (m);
    obstacle_radius [..., M] (m); obstacle_relevant [..., M] bool (active, not overflown);
    target_rel [..., 3], center_rel [..., 3] (m); boundary_margin [...] (m, Eq. 9).
    """

    obstacle_rel: Array
    obstacle_radius: Array
    obstacle_relevant: Array
    target_rel: Array
    center_rel: Array
    boundary_margin: Array


def decode_geometry(obs: Array, env: EnvParams) -> ObservationGeometry:
    """obs `[..., 55]` -> ObservationGeometry with the leading dims `[...]`."""
    obstacles = obs[..., idx.OBSTACLES].reshape((*obs.shape[:-1], -1, idx.OBSTACLE_FEATURES))
    center_rel = obs[..., idx.CENTER_POS] * env.obs_position_scale
    altitude = env.arena_center[2] + jnp.sum(center_rel * obs[..., idx.SELF_GRAVITY], axis=-1)
    height = obstacles[..., 4] * env.z_max
    active = obstacles[..., 5] > 0.5
    return ObservationGeometry(
        obstacle_rel=obstacles[..., 0:3] * env.obs_position_scale,
        obstacle_radius=obstacles[..., 3] * env.arena_radius,
        obstacle_relevant=active & (altitude[..., None] <= height),
        target_rel=obs[..., idx.TARGET_POS] * env.obs_position_scale,
        center_rel=center_rel,
        boundary_margin=obs[..., idx.BOUNDARY_MARGIN] * env.obs_margin_scale,
    )


def surface_distances(geo: ObservationGeometry, env: EnvParams) -> Array:
    """Horizontal surface distance to each obstacle `[..., M]` (section 3.4's geometry)."""
    return geometry.obstacle_surface_distance(geo.obstacle_rel, geo.obstacle_radius, env.uav_radius)


def explicit_risk(obs: Array, env: EnvParams, cfg: TasrpConfig) -> Array:
    """r = max(r_obs, r_bnd) ** gamma_r (Eq. 23) from obs `[..., 55]`: `[...]` in [0, 1]."""
    geo = decode_geometry(obs, env)
    r_obs = geometry.obstacle_risk(
        surface_distances(geo, env), geo.obstacle_relevant, cfg.obstacle_influence
    )
    r_bnd = geometry.boundary_risk(geo.boundary_margin, cfg.boundary_influence)
    return geometry.explicit_risk(r_obs, r_bnd, cfg.risk_exponent)


def teacher_residual(obs: Array, env: EnvParams, cfg: TasrpConfig) -> Array:
    """Teacher reference delta_tea (Eqs. 26-28), (roll, pitch), from obs `[..., 55]`: `[..., 2]`."""
    geo = decode_geometry(obs, env)
    return geometry.teacher_residual(
        geo.obstacle_rel,
        surface_distances(geo, env),
        geo.obstacle_relevant,
        geo.target_rel,
        geo.center_rel,
        geo.boundary_margin,
        influence=cfg.teacher_influence,
        blocking_weight=cfg.blocking_weight,
        boundary_influence=cfg.boundary_influence,
        max_norm=cfg.teacher_max,
    )


def blocking_and_distance(obs: Array, env: EnvParams, cfg: TasrpConfig) -> tuple[Array, Array]:
    """Blocking intensity B = max_k q_k and target distance D = |p_tar| (Eq. 38), `[...]` each."""
    geo = decode_geometry(obs, env)
    scores = geometry.blocking_scores(
        geo.obstacle_rel,
        surface_distances(geo, env),
        geo.obstacle_relevant,
        geo.target_rel,
        cfg.teacher_influence,
        cfg.blocking_weight,
    )
    distance = jnp.sqrt(jnp.sum(jnp.square(geo.target_rel), axis=-1))
    return geometry.blocking_intensity(scores), distance


def blocking_reward(obs: Array, next_obs: Array, env: EnvParams, cfg: TasrpConfig) -> Array:
    """r_blk of Eq. 38 between o_t and o_{t+1} (`[..., 55]` each): `[...]`."""
    block_now, dist_now = blocking_and_distance(obs, env, cfg)
    block_next, dist_next = blocking_and_distance(next_obs, env, cfg)
    return geometry.blocking_improvement_reward(
        block_now,
        block_next,
        dist_now,
        dist_next,
        cfg.blocking_reward_gain,
        cfg.progress_reward_gain,
        cfg.blocking_threshold,
    )
