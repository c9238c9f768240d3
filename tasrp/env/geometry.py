"""Pursuit geometry shared by the environment and TASRP: risk (Eq. 23), fusion (Eqs. 22, 24),
the blocking-obstacle teacher (Eqs. 26-28) and the blocking-improvement reward (Eq. 38).

Every function is pure `jax.numpy`: jittable, vmappable, no Python branching on array values,
and it accepts arbitrary leading batch dims `[...]`. Inputs are in physical units (metres),
already decoded from the observation.

Frames and signs (SPEC §3, §4):

* Policy-side inputs (obstacle, target and arena-centre vectors) are relative vectors in the
  UAV's body frame (x forward, y left, z up). Only their x, y components enter the teacher:
  that is the projection on the roll-pitch correction subspace of section 4.4.
* The obstacle vector points from the UAV to the obstacle's axis point at the UAV's height.
  In the world it is horizontal, so its full norm is the horizontal axis distance in any
  frame; `obstacle_surface_distance` therefore takes the norm of all its components.
* A desired body-frame lateral direction (d_x, d_y) is the residual (roll, pitch) =
  (-d_y, d_x): positive pitch tilts the thrust to +x, positive roll to -y.
* Action layout: index 0 thrust, 1 roll, 2 pitch, 3 yaw.

Teacher composition (the documented choice; section 4.4 names the three terms but gives
no weights). With the principal blocking obstacle k* (largest blocking score, Eq. 26),
its proximity strength s = clip((d_inf^tea - d_surf_k*) / d_inf^tea, 0, 1), the unit normal
n_hat pointing away from it, the bypass tangent t_hat of Eq. 27 and the boundary risk r_bnd:

    tangential bypass   s * t_hat                     (dominant while the obstacle is far)
    normal emergency    s**2 * n_hat                  (catches up only when very close)
    boundary guidance   r_bnd * unit(c_xy)            (towards the arena centre)
    delta_pre           delta_max * (sum of the three)
    delta_tea           Proj_{|.| <= delta_max}(delta_pre)       (Eq. 28)

mapped to (roll, pitch). The obstacle terms vanish when no active obstacle has a positive
blocking score (nothing near, or nothing between the UAV and the target).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def _safe_norm(vec: Array) -> Array:
    """Euclidean norm over the last axis whose gradient stays finite at the zero vector."""
    squared = jnp.sum(vec * vec, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def _unit(vec: Array, eps: float) -> Array:
    """vec / (|vec| + eps) over the last axis (the stabilised normalisation of Eq. 26)."""
    return vec / (_safe_norm(vec)[..., None] + eps)


def _active_mask(active: Array) -> Array:
    """Bool mask from a bool or 0/1 float activation flag xi."""
    return jnp.asarray(active).astype(jnp.float32) > 0.5


def _proximity(distance: Array, influence: float) -> Array:
    """clip((d_inf - d) / d_inf, 0, 1): the shared ramp of Eqs. 23 and 26."""
    return jnp.clip((influence - distance) / influence, 0.0, 1.0)


def obstacle_surface_distance(rel: Array, radius: Array, uav_radius: float) -> Array:
    """Surface distance between the UAV sphere and each cylinder (section 3.4, Eq. 23's d_surf).

    rel [..., M, 2 or 3]: vector UAV -> obstacle axis point at the UAV's height;
    radius [..., M]: cylinder radius r_m.  Returns [..., M]: |rel| - (r_m + r_U).
    """
    return _safe_norm(jnp.asarray(rel)) - (jnp.asarray(radius) + uav_radius)


def boundary_margin(pos: Array, arena_radius: float, z_min: float, z_max: float) -> Array:
    """Boundary margin m_bd = min(R_env - |p_xy|, z - z_min, z_max - z) (Eq. 9).

    pos [..., 3] world position.  Returns [...]; negative outside the arena.
    """
    pos = jnp.asarray(pos)
    lateral = arena_radius - _safe_norm(pos[..., :2])
    above_floor = pos[..., 2] - z_min
    below_ceiling = z_max - pos[..., 2]
    return jnp.minimum(lateral, jnp.minimum(above_floor, below_ceiling))


def obstacle_risk(surface_distance: Array, active: Array, influence: float) -> Array:
    """Obstacle risk r_obs = max over active k of clip((d_inf - d_k) / d_inf, 0, 1) (Eq. 23).

    surface_distance [..., M], active [..., M] (bool or 0/1 float).  Returns [...];
    0 when no slot is active.
    """
    per_obstacle = _proximity(jnp.asarray(surface_distance), influence)
    per_obstacle = jnp.where(_active_mask(active), per_obstacle, 0.0)
    return jnp.max(per_obstacle, axis=-1, initial=0.0)


def boundary_risk(margin: Array, influence: float) -> Array:
    """Boundary risk r_bnd = clip((m_inf - m_bd) / m_inf, 0, 1) (Eq. 23); [...] -> [...]."""
    return _proximity(jnp.asarray(margin), influence)


def explicit_risk(obstacle_risk: Array, boundary_risk: Array, exponent: float) -> Array:
    """Explicit geometric risk r = max(r_obs, r_bnd) ** gamma_r (Eq. 23); [...] -> [...]."""
    return jnp.maximum(jnp.asarray(obstacle_risk), jnp.asarray(boundary_risk)) ** exponent


def fusion_weight(gate: Array, risk: Array, alpha_max: float) -> Array:
    """Fusion weight alpha = alpha_max * gate * r (Eq. 24); [...] -> [...]."""
    return alpha_max * jnp.asarray(gate) * jnp.asarray(risk)


def lateral_to_roll_pitch(lateral: Array) -> Array:
    """Body-frame lateral direction (d_x, d_y) [..., 2] -> residual (roll, pitch) [..., 2].

    (roll, pitch) = (-d_y, d_x): positive pitch tilts the thrust to +x, positive roll to -y
    (SPEC §4).
    """
    lateral = jnp.asarray(lateral)
    return jnp.stack([-lateral[..., 1], lateral[..., 0]], axis=-1)


def embed_roll_pitch(residual: Array) -> Array:
    """The operator M(.) of Eq. 22: (roll, pitch) [..., 2] -> (0, roll, pitch, 0) [..., 4].

    Action index 0 thrust, 1 roll, 2 pitch, 3 yaw; thrust and yaw stay untouched.
    """
    residual = jnp.asarray(residual)
    zero = jnp.zeros_like(residual[..., 0])
    return jnp.stack([zero, residual[..., 0], residual[..., 1], zero], axis=-1)


def blocking_scores(
    obstacle_rel: Array,
    surface_distance: Array,
    active: Array,
    target_rel: Array,
    influence: float,
    blocking_weight: float,
    eps: float = 1e-6,
) -> Array:
    """Target-oriented blocking scores q_k = s_k * b_k ** eta_b (section 4.4, Eq. 26).

    obstacle_rel [..., M, >=2] (only x, y used), surface_distance [..., M], active [..., M],
    target_rel [..., >=2] (only x, y used).  Returns q [..., M], 0 on inactive slots, with
    s_k = clip((d_inf - d_surf_k) / d_inf, 0, 1),  b_k = clip(p_hat_k . g_hat, 0, 1),
    g_hat = target_xy / (|target_xy| + eps),       p_hat_k = obstacle_xy_k / (|.| + eps).
    """
    goal_dir = _unit(jnp.asarray(target_rel)[..., :2], eps)
    obstacle_dir = _unit(jnp.asarray(obstacle_rel)[..., :2], eps)
    strength = _proximity(jnp.asarray(surface_distance), influence)
    alignment = jnp.sum(obstacle_dir * goal_dir[..., None, :], axis=-1)
    projection = jnp.clip(alignment, 0.0, 1.0)
    scores = strength * projection**blocking_weight
    return jnp.where(_active_mask(active), scores, 0.0)


def blocking_intensity(scores: Array) -> Array:
    """Blocking intensity B = max_k q_k (Eq. 38's B_{i,t}); [..., M] -> [...]."""
    return jnp.max(jnp.asarray(scores), axis=-1, initial=0.0)


def principal_blocking_obstacle(scores: Array) -> Array:
    """Principal blocking obstacle k* = argmax_k q_k (Eq. 26); [..., M] -> int [...].

    Ties go to the lowest slot index.
    """
    return jnp.argmax(jnp.asarray(scores), axis=-1)


def bypass_tangent(normal: Array, goal_dir: Array) -> Array:
    """Bypass direction of Eq. 27: the tangent of `normal` that agrees more with `goal_dir`.

    normal [..., 2] unit, pointing away from the obstacle; goal_dir [..., 2].  Candidates
    t1 = (-n_y, n_x) and t2 = (n_y, -n_x) = -t1; returns [..., 2], t1 on a tie.
    """
    normal = jnp.asarray(normal)
    first = jnp.stack([-normal[..., 1], normal[..., 0]], axis=-1)
    first_agreement = jnp.sum(first * jnp.asarray(goal_dir), axis=-1)
    # t2 = -t1, so t1 wins exactly when its dot with the goal direction is non-negative.
    sign = jnp.where(first_agreement >= 0, 1.0, -1.0)
    return first * sign[..., None]


def _clip_norm(vec: Array, max_norm: float) -> Array:
    """Magnitude truncation Proj_{|.| <= max_norm} over the last axis (Eq. 28)."""
    norm = _safe_norm(vec)
    scale = jnp.where(norm > max_norm, max_norm / jnp.where(norm > 0, norm, 1.0), 1.0)
    return vec * scale[..., None]


def teacher_residual(
    obstacle_rel: Array,
    surface_distance: Array,
    active: Array,
    target_rel: Array,
    center_rel: Array,
    boundary_margin: Array,
    *,
    influence: float,
    blocking_weight: float,
    boundary_influence: float,
    max_norm: float,
    eps: float = 1e-6,
) -> Array:
    """Target-oriented blocking-obstacle teacher delta_tea (Eqs. 26-28), in (roll, pitch).

    obstacle_rel [..., M, >=2], surface_distance [..., M], active [..., M], target_rel
    [..., >=2], center_rel [..., >=2] (UAV -> arena centre), boundary_margin [...]; all
    body-frame, only x, y used.  Returns [..., 2] with |delta_tea| <= max_norm.

    The composition of the tangential, normal and boundary terms is the module docstring's.
    """
    obstacle_xy = jnp.asarray(obstacle_rel)[..., :2]
    surface_distance = jnp.asarray(surface_distance)
    scores = blocking_scores(
        obstacle_xy, surface_distance, active, target_rel, influence, blocking_weight, eps
    )
    principal = principal_blocking_obstacle(scores)
    has_blocker = blocking_intensity(scores) > 0

    principal_xy = jnp.take_along_axis(obstacle_xy, principal[..., None, None], axis=-2)[..., 0, :]
    principal_distance = jnp.take_along_axis(surface_distance, principal[..., None], axis=-1)
    strength = _proximity(principal_distance[..., 0], influence)

    normal = _unit(-principal_xy, eps)
    goal_dir = _unit(jnp.asarray(target_rel)[..., :2], eps)
    tangent = bypass_tangent(normal, goal_dir)
    obstacle_term = strength[..., None] * tangent + (strength**2)[..., None] * normal
    obstacle_term = jnp.where(has_blocker[..., None], obstacle_term, 0.0)

    to_center = _unit(jnp.asarray(center_rel)[..., :2], eps)
    boundary_term = boundary_risk(boundary_margin, boundary_influence)[..., None] * to_center

    lateral = _clip_norm(max_norm * (obstacle_term + boundary_term), max_norm)
    return lateral_to_roll_pitch(lateral)


def blocking_improvement_reward(
    block_now: Array,
    block_next: Array,
    dist_now: Array,
    dist_next: Array,
    blocking_gain: float,
    progress_gain: float,
    threshold: float,
) -> Array:
    """Blocking-improvement reward r_blk (Eq. 38); every input and the output [...].

    (lambda_blk [B_t - B_{t+1}]_+ + lambda_prog [D_t - D_{t+1}]_+) * 1(B_t > tau_blk).
    """
    block_now = jnp.asarray(block_now)
    less_blocked = jnp.maximum(block_now - jnp.asarray(block_next), 0.0)
    closer = jnp.maximum(jnp.asarray(dist_now) - jnp.asarray(dist_next), 0.0)
    gated = block_now > threshold
    return jnp.where(gated, blocking_gain * less_blocked + progress_gain * closer, 0.0)
