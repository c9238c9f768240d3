"""Kinematic target motion (SPEC §3): 64 mixed-scenario layouts, 500 actions (10 s) each,
with two pursuers flying straight at the target at 1.2 m/s so the flee term is exercised.

Checked at every step: inside the arena, outside every active obstacle, constant speed
except on steps where `keep_feasible` had to move the point, heading turned by at most
3 rad/s x dt, waypoints inside the waypoint region and renewed on arrival. The steering
terms and the projection are also checked on planted values.
"""

import numpy as np
import pytest
from envsetup import SHARED_PROGRAMS, layout_draws

from tasrp.env.params import EnvParams  # before jax: `import tasrp` sets the CPU XLA flag
from tasrp.env.target import (
    TargetState,
    desired_direction,
    init_target,
    keep_feasible,
    step_target,
    turn_towards,
)

# isort: split
import jax
import jax.numpy as jnp

pytestmark = SHARED_PROGRAMS

P = EnvParams()
ENVS, STEPS = 64, 500
PURSUER_SPEED = 1.2
TOL = 1e-5


def projection_needed(target: TargetState, obstacles, pursuers) -> jax.Array:
    """[] bool: the step along the turned heading ends inside an obstacle or outside the arena,
    so `keep_feasible` moves it (recomputed here, outside `step_target`)."""
    heading = target.vel / jnp.linalg.norm(target.vel)
    desired = desired_direction(target, obstacles, pursuers, P)
    heading = turn_towards(heading, desired, P.target_max_turn_rate * P.action_dt)
    raw = target.pos + target.speed * heading * P.action_dt
    return jnp.linalg.norm(keep_feasible(raw, obstacles, P) - raw) > 1e-6


def episode(key, target_pos, speed, obstacles, uav_pos):
    """One env: -> per step positions [T, 3], velocities [T, 3], waypoints [T, 3],
    whether the step was projected [T] and the pursuers [T, 2, 3]."""
    k_init, k_steps = jax.random.split(key)
    target = init_target(k_init, target_pos, speed, obstacles, P)

    def body(carry, k):
        target, pursuers = carry
        projected = projection_needed(target, obstacles, pursuers)
        target = step_target(k, target, obstacles, pursuers, P)
        chase = target.pos[None] - pursuers
        chase = chase / jnp.linalg.norm(chase, axis=-1, keepdims=True)
        pursuers = pursuers + PURSUER_SPEED * P.action_dt * chase
        out = (target.pos, target.vel, target.waypoint, projected, pursuers)
        return (target, pursuers), out

    _, out = jax.lax.scan(body, (target, uav_pos), jax.random.split(k_steps, STEPS))
    return out


run = jax.jit(jax.vmap(episode))


@pytest.fixture(scope="module")
def motion():
    d = layout_draws("mixed")
    args = (d["target_pos"][:ENVS], d["target_speed"][:ENVS], d["obstacles"][:ENVS])
    keys = jax.random.split(jax.random.PRNGKey(99), ENVS)
    out = run(keys, *args, d["uav_pos"][:ENVS])
    names = ("pos", "vel", "waypoint", "projected", "pursuers")
    return {n: np.asarray(x) for n, x in zip(names, out, strict=True)} | {
        "speed": d["target_speed"][:ENVS],
        "obstacles": d["obstacles"][:ENVS],
        "keys": keys,
        "args": args + (d["uav_pos"][:ENVS],),
    }


def test_target_stays_inside_the_arena(motion):
    pos = motion["pos"]  # [B, T, 3]
    assert np.linalg.norm(pos[..., :2], axis=-1).max() <= P.arena_radius - P.target_radius + TOL
    assert pos[..., 2].min() >= P.z_min + P.target_radius - TOL
    assert pos[..., 2].max() <= P.z_max - P.target_radius + TOL


def test_target_never_enters_an_obstacle(motion):
    pos, obs = motion["pos"], motion["obstacles"]  # [B, T, 3], [B, M, 5]
    axis = np.linalg.norm(pos[:, :, None, :2] - obs[:, None, :, :2], axis=-1)  # [B, T, M]
    surface = axis - obs[:, None, :, 2]
    below_top = pos[:, :, None, 2] <= obs[:, None, :, 3]
    active = obs[:, None, :, 4] > 0
    blocked = active & below_top
    assert surface[blocked].min() >= P.target_radius - TOL


def test_speed_is_constant_unless_projected(motion):
    vel, speed = motion["vel"], motion["speed"]
    projected = motion["projected"]  # [B, T]
    measured = np.linalg.norm(vel, axis=-1)
    free = ~projected
    np.testing.assert_allclose(
        measured[free], np.broadcast_to(speed[:, None], measured.shape)[free], rtol=1e-4
    )
    # Projections are the exception (contact with an obstacle or the boundary).
    assert projected.mean() < 0.05, projected.mean()


def test_heading_turns_at_most_the_turn_rate(motion):
    vel = motion["vel"]
    projected = motion["projected"]
    unit = vel / np.linalg.norm(vel, axis=-1, keepdims=True)
    cos = np.clip(np.sum(unit[:, 1:] * unit[:, :-1], -1), -1, 1)
    turned = np.arccos(cos)
    free = ~projected[:, 1:] & ~projected[:, :-1]
    limit = P.target_max_turn_rate * P.action_dt
    assert turned[free].max() <= limit + 1e-3
    assert turned[free].max() >= 0.9 * limit  # the limit is reached: the target does turn


def test_waypoints_inside_region_and_renewed(motion):
    wp = motion["waypoint"]
    assert np.linalg.norm(wp[..., :2], axis=-1).max() <= P.target_waypoint_radius + TOL
    assert wp[..., 2].min() >= P.target_waypoint_z_range[0] - TOL
    assert wp[..., 2].max() <= P.target_waypoint_z_range[1] + TOL
    renewals = (np.abs(np.diff(wp, axis=1)).max(-1) > 0).sum(1)  # [B]
    assert (renewals >= 1).mean() > 0.9  # 10 s at ~1.2 m/s: several waypoints reached


def test_chasing_pursuers_come_close(motion):
    pos, pursuers = motion["pos"], motion["pursuers"]
    dist = np.linalg.norm(pursuers - pos[:, :, None], axis=-1).min(-1)  # [B, T]
    assert (dist < P.target_pursuer_avoid).mean() > 0.1  # the chase does get close


def test_motion_is_deterministic_given_the_key(motion):
    again = run(motion["keys"], *motion["args"])
    np.testing.assert_array_equal(np.asarray(again[0]), motion["pos"])


# ---------------------------------------------------------------- planted steering cases

NO_OBSTACLES = jnp.zeros((5, 5))
FAR_AWAY = jnp.array([[-2.0, -2.0, 0.5], [-2.0, 2.0, 0.5]])


def planted(pos, waypoint) -> TargetState:
    pos = jnp.asarray(pos, jnp.float32)
    return TargetState(pos, jnp.array([1.0, 0.0, 0.0]), jnp.asarray(1.0), jnp.asarray(waypoint))


def test_desired_direction_flees_a_close_pursuer():
    target = planted([0.0, 0.0, 1.5], [1.0, 0.0, 1.5])  # goal straight along +x
    direction = lambda pursuers: desired_direction(target, NO_OBSTACLES, pursuers, P)  # noqa: E731
    np.testing.assert_allclose(direction(FAR_AWAY), [1, 0, 0], atol=1e-5)
    # A pursuer 1.2 m ahead is beyond the 1.0 m avoidance distance: no effect.
    ahead = FAR_AWAY.at[0].set(jnp.array([1.2, 0.0, 1.5]))
    np.testing.assert_allclose(direction(ahead), [1, 0, 0], atol=1e-5)
    # 0.2 m ahead: goal 1 - 1.5 x (1 - 0.2 / 1.0) = -0.2 along x -> turn back.
    close = FAR_AWAY.at[0].set(jnp.array([0.2, 0.0, 1.5]))
    np.testing.assert_allclose(direction(close), [-1, 0, 0], atol=1e-5)
    # 0.5 m to the left (+y): 1.5 x 0.5 = 0.75 away from it, added to the goal.
    left = FAR_AWAY.at[0].set(jnp.array([0.0, 0.5, 1.5]))
    np.testing.assert_allclose(direction(left), np.array([1, -0.75, 0]) / 1.25, atol=1e-5)


def test_desired_direction_avoids_obstacles_and_boundary():
    target = planted([0.0, 0.0, 1.5], [1.0, 0.0, 1.5])
    # Obstacle axis 0.6 m to the left, radius 0.25: surface 0.35 - 0.05 = 0.3 m away, half of
    # the 0.6 m avoidance distance -> push 2 x 0.5 = 1.0 to the right.
    obstacles = NO_OBSTACLES.at[0].set(jnp.array([0.0, 0.6, 0.25, 2.8, 1.0]))
    got = desired_direction(target, obstacles, FAR_AWAY, P)
    np.testing.assert_allclose(got, np.array([1, -1, 0]) / np.sqrt(2), atol=1e-5)
    # The same obstacle when the target flies above its top (2.8 m + 0.05 m) is ignored ...
    high = planted([0.0, 0.0, 2.9], [1.0, 0.0, 2.9])
    # ... only the ceiling, 0.1 m away (push 2 x 0.8 down), acts.
    got = desired_direction(high, obstacles, FAR_AWAY, P)
    np.testing.assert_allclose(got, np.array([1, 0, -1.6]) / np.hypot(1, 1.6), atol=1e-5)
    # 0.25 m from the ceiling (0.5 m avoidance): push 2 x 0.5 = 1.0 down.
    ceiling = planted([0.0, 0.0, 2.75], [1.0, 0.0, 2.75])
    got = desired_direction(ceiling, obstacles, FAR_AWAY, P)
    np.testing.assert_allclose(got, np.array([1, -1, -1]) / np.sqrt(3), atol=1e-5)


def test_turn_towards_limits_the_angle():
    limit = P.target_max_turn_rate * P.action_dt  # 0.06 rad
    x, y = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(turn_towards(x, y, limit), [np.cos(0.06), np.sin(0.06), 0], 1e-5)
    small = jnp.array([np.cos(0.02), np.sin(0.02), 0.0])
    np.testing.assert_allclose(turn_towards(x, small, limit), small, atol=1e-4)
    # Antiparallel: turn by the limit about some horizontal perpendicular.
    back = np.asarray(turn_towards(x, -x, limit))
    np.testing.assert_allclose(back[0], np.cos(0.06), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(back), 1.0, atol=1e-5)
    assert abs(back[2]) < 1e-6


def test_keep_feasible_projects_out_of_obstacles_and_into_the_arena():
    obstacles = NO_OBSTACLES.at[2].set(jnp.array([1.0, 0.0, 0.3, 2.8, 1.0]))
    # Inside the cylinder, 0.1 m from its axis towards +y: pushed out radially to
    # r + target radius + 0.01 = 0.36 m.
    got = keep_feasible(jnp.array([1.0, 0.1, 1.5]), obstacles, P)
    np.testing.assert_allclose(got, [1.0, 0.36, 1.5], atol=1e-5)
    # Above the cylinder's top: left alone. An inactive slot never pushes.
    np.testing.assert_allclose(
        keep_feasible(jnp.array([1.0, 0.1, 2.9]), obstacles, P), [1.0, 0.1, 2.9]
    )
    inactive = obstacles.at[2, 4].set(0.0)
    np.testing.assert_allclose(
        keep_feasible(jnp.array([1.0, 0.1, 1.5]), inactive, P), [1.0, 0.1, 1.5]
    )
    # Outside the arena: back onto the 2.95 m circle; z clipped to [0.35, 2.95].
    got = keep_feasible(jnp.array([0.0, -3.4, 0.1]), obstacles, P)
    np.testing.assert_allclose(got, [0.0, -2.95, 0.35], atol=1e-5)
    got = keep_feasible(jnp.array([1.8, 2.4, 3.2]), obstacles, P)
    np.testing.assert_allclose(got, [1.77, 2.36, 2.95], atol=1e-5)
