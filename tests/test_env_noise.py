"""Observation noise (section 5.1.4, SPEC §3): measured per-channel-group standard deviations
against the SPEC values, untouched static channels, the clean / noisy mode switch, and the
noise stds as a traced value of the env state (docs/training.md "Run batches")."""

import numpy as np
import pytest

import tasrp.env as tenv  # before jax: `import tasrp` sets the CPU XLA flag
from tasrp.env import layout_index as ix
from tasrp.env.observation import (
    PhysicalState,
    add_noise,
    encode_observation,
    observation_noise_std,
    observation_parts,
)

# isort: split
import jax
import jax.numpy as jnp

SAMPLES = 4000
NOISY = tenv.make_env(noise="noisy")
CLEAN = tenv.make_env(noise="clean")
P = NOISY.params


def quiet_state() -> PhysicalState:
    """Every channel far from its clip bound (noise is added before clipping), a tilted UAV 0
    so body and world frames differ, two active obstacles and stale numbers in an inactive
    slot."""
    obstacles = np.zeros((5, 5), np.float32)
    obstacles[1] = [0.8, 0.4, 0.3, 2.8, 1.0]
    obstacles[2] = [-0.5, 1.0, 0.25, 2.8, 1.0]
    obstacles[4] = [0.5, -0.5, 0.3, 2.8, 0.0]
    tilt = np.array([np.cos(0.2), np.sin(0.2) * 0.6, 0.0, np.sin(0.2) * 0.8])
    return PhysicalState(
        uav_pos=jnp.array([[0.1, -0.2, 1.6], [0.6, 0.3, 1.4]]),
        uav_vel=jnp.array([[0.3, -0.2, 0.1], [0.0, 0.5, 0.0]]),
        uav_quat=jnp.asarray(np.stack([tilt, [1.0, 0.0, 0.0, 0.0]]), jnp.float32),
        uav_angvel=jnp.array([[0.2, -0.1, 0.3], [0.0, 0.1, 0.0]]),
        target_pos=jnp.array([1.2, 0.8, 1.7]),
        target_vel=jnp.array([0.6, -0.4, 0.2]),
        obstacles=jnp.asarray(obstacles),
    )


@jax.jit
def noisy_and_clean(keys: jax.Array, state: PhysicalState) -> tuple[jax.Array, jax.Array]:
    """keys [S, 2] -> noisy observations [S, 2, 55] of `state` and its clean one [2, 55]."""
    parts = observation_parts(state, P)
    noisy = jax.vmap(lambda k: encode_observation(add_noise(k, parts, P), P))(keys)
    return noisy, encode_observation(parts, P)


@pytest.fixture(scope="module")
def noise_samples() -> tuple[np.ndarray, np.ndarray]:
    keys = jax.random.split(jax.random.PRNGKey(5), SAMPLES)
    noisy, clean = noisy_and_clean(keys, quiet_state())
    return np.asarray(noisy), np.asarray(clean)


def channel_groups() -> dict[str, tuple[np.ndarray, float, float]]:
    """group -> (observation indices, scale back to the noise's units, SPEC std)."""
    obstacle_dp = np.concatenate(
        [np.arange(21 + 6 * slot, 24 + 6 * slot) for slot in (1, 2)]  # active slots only
    )
    rng = lambda s: np.arange(s.start, s.stop)  # noqa: E731
    return {
        "relative positions (m)": (
            np.concatenate([rng(ix.TARGET_POS), rng(ix.TEAM_POS), obstacle_dp]),
            P.obs_position_scale,
            0.05,
        ),
        "velocities (m/s)": (
            np.concatenate([rng(ix.SELF_VEL), rng(ix.TARGET_VEL), rng(ix.TEAM_VEL)]),
            P.obs_velocity_scale,
            0.03,
        ),
        "angular velocity (rad/s)": (rng(ix.SELF_ANGVEL), P.obs_angvel_scale, 0.02),
        "boundary features (normalised)": (
            np.append(rng(ix.CENTER_POS), ix.BOUNDARY_MARGIN),
            1.0,
            0.03,
        ),
    }


@pytest.mark.parametrize("group", list(channel_groups()))
def test_noise_std_per_channel_group(noise_samples, group):
    noisy, clean = noise_samples
    idx, scale, spec = channel_groups()[group]
    assert np.abs(clean[:, idx]).max() < 0.6  # no clipping at the bounds
    diff = (noisy - clean[None])[:, :, idx] * scale  # [S, 2, K]
    # Zero mean and the SPEC std, channel by channel (4,000 x 2 samples each: the std of a
    # std estimate is ~0.8 %) and pooled over the group.
    np.testing.assert_allclose(diff.mean(axis=(0, 1)), 0.0, atol=0.1 * spec)
    per_channel = diff.std(axis=(0, 1))
    np.testing.assert_allclose(per_channel, spec, rtol=0.05)
    np.testing.assert_allclose(diff.std(), spec, rtol=0.02)


def test_noise_is_independent_across_channels_and_agents(noise_samples):
    noisy, clean = noise_samples
    idx = np.concatenate([channel_groups()[g][0] for g in channel_groups()])
    diff = (noisy - clean[None])[:, :, idx].reshape(SAMPLES, -1)
    corr = np.corrcoef(diff, rowvar=False)
    off_diagonal = corr[~np.eye(corr.shape[0], dtype=bool)]
    assert np.abs(off_diagonal).max() < 0.08  # 4,000 samples: |r| ~ 0.016 by chance


def test_static_channels_and_inactive_slots_untouched(noise_samples):
    noisy, clean = noise_samples
    slots = noisy[:, :, ix.OBSTACLES].reshape(SAMPLES, 2, 5, ix.OBSTACLE_FEATURES)
    clean_slots = clean[:, ix.OBSTACLES].reshape(2, 5, ix.OBSTACLE_FEATURES)
    # radius / R_env, height / z_max, flag: exact in every sample.
    np.testing.assert_array_equal(
        slots[..., 3:], np.broadcast_to(clean_slots[..., 3:], slots[..., 3:].shape)
    )
    np.testing.assert_array_equal(slots[:, :, [0, 3, 4]], 0.0)  # inactive slots stay zero
    # The gravity direction is not a noisy channel either.
    np.testing.assert_array_equal(
        noisy[:, :, ix.SELF_GRAVITY], np.broadcast_to(clean[:, ix.SELF_GRAVITY], (SAMPLES, 2, 3))
    )


def test_noisy_values_are_clipped_to_the_channel_bounds():
    # UAV 1 (level) sees the target 5.95 m ahead: within one noise std of the +6 m bound.
    far = quiet_state()._replace(target_pos=jnp.array([6.55, 0.3, 1.4]))
    noisy, _ = noisy_and_clean(jax.random.split(jax.random.PRNGKey(9), SAMPLES), far)
    assert np.abs(np.asarray(noisy)).max() <= 1.0
    assert (np.asarray(noisy)[:, 1, ix.TARGET_POS.start] == 1.0).any()


def test_env_mode_switch():
    """The env's own observation path: noisy mode differs from the clean encoding of the same
    physical state with the SPEC position std; clean mode adds nothing."""
    state = quiet_state()
    keys = jax.random.split(jax.random.PRNGKey(3), 512)
    # `_observe` is what reset, reset_payload and step call for every observation.
    both = jax.jit(
        lambda keys: (
            encode_observation(observation_parts(state, P), P),
            jax.vmap(CLEAN._observe, (0, None))(keys, state),
            jax.vmap(NOISY._observe, (0, None))(keys, state),
        )
    )
    clean, from_clean, from_noisy = (np.asarray(x) for x in both(keys))
    # Clean mode adds a noise of std 0: equal up to the compiler's rounding (1 ulp: the direct
    # encoding of this constant state is folded at compile time).
    np.testing.assert_allclose(
        from_clean, np.broadcast_to(clean, from_clean.shape), rtol=1e-6, atol=1e-8
    )
    dp = (from_noisy - clean[None])[:, :, ix.TARGET_POS] * P.obs_position_scale
    np.testing.assert_allclose(dp.std(), 0.05, rtol=0.05)


def test_the_noise_stds_are_a_traced_value_of_the_env_state():
    """A clean env given the noisy stds draws the noisy env's noise (same keys, same values up
    to 1 ulp of rounding: there the stds are compile-time constants), through reset and step,
    and given zeros it is the clean env: one compiled env serves clean and noisy runs."""
    np.testing.assert_array_equal(observation_noise_std(CLEAN.params), np.zeros(4))
    noisy_std = observation_noise_std(P)
    np.testing.assert_allclose(noisy_std, [0.05, 0.03, 0.02, 0.03], rtol=1e-6)
    key, action = jax.random.PRNGKey(4), jnp.full((2, 4), 0.1)

    def reset_and_step(env, std=None) -> list[np.ndarray]:
        state = env.reset(key, noise_std=std)
        return [state.obs, env.step(state, action).obs]

    traced = jax.jit(lambda std: reset_and_step(CLEAN, std))
    for std, env in ((noisy_std, NOISY), (jnp.zeros(4), CLEAN)):
        for got, want in zip(traced(std), jax.jit(lambda e=env: reset_and_step(e))(), strict=True):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-8)
    assert not np.array_equal(traced(noisy_std)[0], traced(jnp.zeros(4))[0])
