"""Frames (Eq. 5) and the observation / global-state layout (Eqs. 3-9, layout_index)."""

import math

import numpy as np
import pytest

import tasrp.env.layout_index as ix  # before jax: `import tasrp` sets the CPU XLA flag
from tasrp.env.frames import body_to_world, quat_to_matrix, world_to_body
from tasrp.env.observation import (
    PhysicalState,
    decode_observation,
    encode_observation,
    global_state,
    observation_parts,
)
from tasrp.env.params import EnvParams

# isort: split
import jax
import jax.numpy as jnp

P = EnvParams()
S45 = math.sqrt(0.5)
YAW_90 = np.array([S45, 0.0, 0.0, S45])  # 90 deg about world z
ROLL_90 = np.array([S45, S45, 0.0, 0.0])  # 90 deg about x
PITCH_90 = np.array([S45, 0.0, S45, 0.0])  # 90 deg about y
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])

# Body-to-world matrices written out by hand: columns are the body axes in the world.
RZ = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
RX = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
RY = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion product a * b, (w, x, y, z): rotate by b, then by a."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


# ---------------------------------------------------------------- rotations


@pytest.mark.parametrize(
    ("quat", "matrix"), [(YAW_90, RZ), (ROLL_90, RX), (PITCH_90, RY), (LEVEL, np.eye(3))]
)
def test_quat_to_matrix_quarter_turns(quat, matrix):
    np.testing.assert_allclose(quat_to_matrix(jnp.asarray(quat)), matrix, atol=1e-6)
    # Any norm: the quaternion is normalised first.
    np.testing.assert_allclose(quat_to_matrix(jnp.asarray(3.0 * quat)), matrix, atol=1e-6)


def test_quat_to_matrix_composition_and_batch():
    composed = hamilton(YAW_90, ROLL_90)  # roll first, then yaw
    np.testing.assert_allclose(quat_to_matrix(jnp.asarray(composed)), RZ @ RX, atol=1e-6)
    batch = jnp.asarray(np.stack([YAW_90, ROLL_90, PITCH_90, composed]))
    np.testing.assert_allclose(quat_to_matrix(batch), np.stack([RZ, RX, RY, RZ @ RX]), atol=1e-6)


def test_world_to_body_hand_values():
    # Yawed 90 deg left: a point 3 m along world +y is straight ahead, world +x is to the right.
    rz = quat_to_matrix(jnp.asarray(YAW_90))
    np.testing.assert_allclose(world_to_body(rz, jnp.array([0.0, 3.0, 0.0])), [3, 0, 0], atol=1e-6)
    np.testing.assert_allclose(world_to_body(rz, jnp.array([1.0, 0.0, 0.0])), [0, -1, 0], atol=1e-6)
    # Pitched 90 deg about +y: the nose points down, so world -z is body +x.
    ry = quat_to_matrix(jnp.asarray(PITCH_90))
    np.testing.assert_allclose(world_to_body(ry, jnp.array([0.0, 0.0, -1.0])), [1, 0, 0], atol=1e-6)
    # Rolled 90 deg about +x: body y is world +z.
    rx = quat_to_matrix(jnp.asarray(ROLL_90))
    np.testing.assert_allclose(world_to_body(rx, jnp.array([0.0, 0.0, 2.0])), [0, 2, 0], atol=1e-6)


def test_world_to_body_sets_of_vectors_and_round_trip():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(2, 4))
    vecs = rng.normal(size=(2, 5, 3))
    rot = quat_to_matrix(jnp.asarray(quats))
    expected = np.einsum("bji,bkj->bki", np.asarray(rot), vecs)  # R^T v for each vector
    for b in range(2):
        for k in range(5):
            np.testing.assert_allclose(expected[b, k], np.asarray(rot[b]).T @ vecs[b, k], 1e-5)
    got = world_to_body(rot, jnp.asarray(vecs))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    back = body_to_world(rot, world_to_body(rot, jnp.asarray(vecs[:, 0])))
    np.testing.assert_allclose(back, vecs[:, 0], atol=1e-5)


# ---------------------------------------------------------------- observation layout


def obstacle_table() -> np.ndarray:
    table = np.zeros((5, 5), np.float32)
    table[0] = [1.0, 0.0, 0.3, 2.8, 1.0]  # active, 1 m along world +x of UAV 0
    table[3] = [-1.0, 2.0, 0.25, 2.8, 1.0]  # active
    table[4] = [0.5, 0.5, 0.3, 2.8, 0.0]  # inactive slot with stale numbers: must read zero
    return table


def planted_state() -> PhysicalState:
    """UAV 0 at the arena axis, 1.5 m up, yawed 90 deg left; UAV 1 level at (0, -1, 1.0)."""
    return PhysicalState(
        uav_pos=jnp.array([[0.0, 0.0, 1.5], [0.0, -1.0, 1.0]]),
        uav_vel=jnp.array([[0.0, 2.0, 0.0], [1.0, 0.0, -0.5]]),
        uav_quat=jnp.asarray(np.stack([YAW_90, LEVEL])),
        uav_angvel=jnp.array([[0.5, -1.0, 2.0], [0.0, 0.0, 0.0]]),
        target_pos=jnp.array([0.0, 3.0, 1.5]),  # straight ahead of UAV 0 at 3 m
        target_vel=jnp.array([-1.2, 0.0, 0.0]),
        obstacles=jnp.asarray(obstacle_table()),
    )


def encoded(state: PhysicalState) -> np.ndarray:
    return np.asarray(encode_observation(observation_parts(state, P), P))


def test_observation_size_and_slices_hold_their_channels():
    obs = encoded(planted_state())
    assert obs.shape == (2, ix.OBS_SIZE) == (2, 55)
    o = obs[0]
    np.testing.assert_allclose(o[ix.SELF_VEL], [2.0 / 4, 0, 0], atol=1e-6)  # world +y = ahead
    np.testing.assert_allclose(o[ix.SELF_ANGVEL], [0.05, -0.1, 0.2], atol=1e-6)  # body, / 10
    np.testing.assert_allclose(o[ix.SELF_GRAVITY], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(o[ix.TARGET_POS], [3.0 / 6, 0, 0], atol=1e-6)
    np.testing.assert_allclose(o[ix.TARGET_VEL], [0, 1.2 / 4, 0], atol=1e-6)  # world -x = left
    np.testing.assert_allclose(o[ix.TEAM_POS], [-1 / 6, 0, -0.5 / 6], atol=1e-6)  # behind, below
    np.testing.assert_allclose(o[ix.TEAM_VEL], [0, -1 / 4, -0.5 / 4], atol=1e-6)
    slots = o[ix.OBSTACLES].reshape(5, ix.OBSTACLE_FEATURES)
    # Obstacle 0 at world (1, 0): to the right in the yawed body frame, at the UAV's height.
    np.testing.assert_allclose(slots[0], [0, -1 / 6, 0, 0.1, 2.8 / 3, 1], atol=1e-6)
    np.testing.assert_allclose(slots[3], [2 / 6, 1 / 6, 0, 0.25 / 3, 2.8 / 3, 1], atol=1e-6)
    np.testing.assert_array_equal(slots[[1, 2, 4]], 0.0)
    np.testing.assert_allclose(o[ix.CENTER_POS], [0, 0, 0.15 / 6], atol=1e-6)
    # m_bd = min(3 - 0, 1.5 - 0.3, 3.0 - 1.5) = 1.2 (Eq. 9), / 3.
    np.testing.assert_allclose(o[ix.BOUNDARY_MARGIN], 0.4, atol=1e-6)
    # UAV 1 is level: its teammate at world (0, +1, +0.5) is to the left and above.
    np.testing.assert_allclose(obs[1, ix.TEAM_POS], [0, 1 / 6, 0.5 / 6], atol=1e-6)
    np.testing.assert_allclose(obs[1, ix.TARGET_POS], [0, 4 / 6, 0.5 / 6], atol=1e-6)
    np.testing.assert_allclose(obs[1, ix.BOUNDARY_MARGIN], 0.7 / 3, atol=1e-6)


def test_observation_scaling_clips_to_unit_box():
    state = planted_state()._replace(
        uav_vel=jnp.array([[0.0, 9.0, 0.0], [0.0, 0.0, 0.0]]),
        uav_angvel=jnp.array([[-30.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        target_pos=jnp.array([0.0, 10.0, 1.5]),
        target_vel=jnp.array([0.0, -6.0, 0.0]),
    )
    o = encoded(state)[0]
    np.testing.assert_allclose(o[ix.SELF_VEL], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(o[ix.SELF_ANGVEL], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(o[ix.TARGET_POS], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(o[ix.TARGET_VEL], [-1, 0, 0], atol=1e-6)
    assert np.all(np.abs(encoded(state)) <= 1.0)
    # Outside the arena the margin goes negative (clipped at -1 far out).
    outside = planted_state()._replace(uav_pos=jnp.array([[0.0, 0.0, 1.5], [0.0, -12.0, 1.0]]))
    np.testing.assert_allclose(encoded(outside)[1, ix.BOUNDARY_MARGIN], -1.0)


def test_decode_inverts_encode_within_clipping():
    rng = np.random.default_rng(1)
    table = obstacle_table()
    table[[0, 3], :2] = rng.uniform(-2.0, 2.0, size=(2, 2))
    state = PhysicalState(
        uav_pos=jnp.asarray(rng.uniform([-1.5, -1.5, 0.5], [1.5, 1.5, 2.5], size=(2, 3))),
        uav_vel=jnp.asarray(rng.uniform(-2, 2, size=(2, 3))),
        uav_quat=jnp.asarray(rng.normal(size=(2, 4))),
        uav_angvel=jnp.asarray(rng.uniform(-8, 8, size=(2, 3))),
        target_pos=jnp.array([2.0, 1.0, 1.8]),
        target_vel=jnp.array([0.5, -0.8, 0.1]),
        obstacles=jnp.asarray(table),
    )
    parts = observation_parts(state, P)
    decoded = decode_observation(encode_observation(parts, P), P)
    for name in parts._fields:
        want, got = np.asarray(getattr(parts, name)), np.asarray(getattr(decoded, name))
        if name in ("obstacle_radius", "obstacle_height"):
            want = want * np.asarray(parts.obstacle_active)  # inactive slots read zero
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5, err_msg=name)
    # A clipped channel decodes to the clip bound, in physical units.
    far = state._replace(target_pos=jnp.array([0.0, 0.0, 40.0]))
    back = decode_observation(encode_observation(observation_parts(far, P), P), P)
    rel = np.asarray(observation_parts(far, P).target_rel)
    np.testing.assert_allclose(back.target_rel, np.clip(rel, -6.0, 6.0), rtol=1e-5, atol=1e-5)


def test_global_state_layout():
    state = planted_state()
    gs = np.asarray(global_state(state, P))
    assert gs.shape == (ix.GLOBAL_STATE_SIZE,) == (57,)
    uav = gs[: 2 * ix.UAV_STATE_SIZE].reshape(2, ix.UAV_STATE_SIZE)
    np.testing.assert_allclose(uav[:, 0:3], np.asarray(state.uav_pos) / 3.0, atol=1e-6)
    np.testing.assert_allclose(uav[:, 3:6], np.asarray(state.uav_vel) / 4.0, atol=1e-6)
    np.testing.assert_allclose(uav[:, 6:10], np.asarray(state.uav_quat), atol=1e-6)
    np.testing.assert_allclose(uav[:, 10:13], np.asarray(state.uav_angvel) / 10.0, atol=1e-6)
    np.testing.assert_allclose(gs[26:29], [0, 1, 0.5], atol=1e-6)
    np.testing.assert_allclose(gs[29:32], [-0.3, 0, 0], atol=1e-6)
    obstacles = gs[32:].reshape(5, 5)
    np.testing.assert_allclose(obstacles[0], [1 / 3, 0, 0.1, 2.8 / 3, 1], atol=1e-6)


def test_observation_is_jittable_and_vmappable():
    state = planted_state()
    batch = jax.tree.map(lambda x: jnp.stack([x, x, x]), state)
    fn = jax.jit(jax.vmap(lambda s: encode_observation(observation_parts(s, P), P)))
    out = np.asarray(fn(batch))
    assert out.shape == (3, 2, 55)
    np.testing.assert_allclose(out[1], encoded(state), atol=1e-6)
