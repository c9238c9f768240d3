"""Pursuit geometry (tasrp.env.geometry): hand-computed values at planted positions, a slow
Python reference for the teacher, and jit / vmap / batch-dim invariance."""

import functools
import math

import numpy as np
import pytest

import tasrp.env.geometry as geo  # before jax: `import tasrp` sets the CPU XLA flag

# isort: split
import jax
import jax.numpy as jnp

INFLUENCE = 1.6  # teacher influence d_inf^tea (Table 5)
MAX_NORM = 0.22  # |delta_tea| bound (Table 5)
BOUNDARY_INFLUENCE = 0.35  # m_inf^bnd (Table 5)


def teacher(obstacle_rel, surface, active, target, center, margin, blocking_weight=1.0):
    return geo.teacher_residual(
        jnp.asarray(obstacle_rel, jnp.float32),
        jnp.asarray(surface, jnp.float32),
        jnp.asarray(active),
        jnp.asarray(target, jnp.float32),
        jnp.asarray(center, jnp.float32),
        jnp.asarray(margin, jnp.float32),
        influence=INFLUENCE,
        blocking_weight=blocking_weight,
        boundary_influence=BOUNDARY_INFLUENCE,
        max_norm=MAX_NORM,
    )


# ---------------------------------------------------------------- distances and risks


def test_surface_distance_planted():
    rel = jnp.array([[3.0, 4.0, 0.0], [0.0, -1.0, 0.0], [0.2, 0.0, 0.0]])
    radius = jnp.array([0.3, 0.25, 0.3])
    got = geo.obstacle_surface_distance(rel, radius, 0.05)
    np.testing.assert_allclose(got, [5.0 - 0.35, 1.0 - 0.30, 0.2 - 0.35], atol=1e-6)
    # Two-component input gives the same as the three-component one with z = 0.
    got_2d = geo.obstacle_surface_distance(rel[:, :2], radius, 0.05)
    np.testing.assert_allclose(got_2d, got, atol=1e-6)
    # A body-frame vector of a tilted UAV has a z part; its full norm is what counts.
    tilted = geo.obstacle_surface_distance(jnp.array([[0.6, 0.0, 0.8]]), jnp.array([0.2]), 0.05)
    np.testing.assert_allclose(tilted, [0.75], atol=1e-6)


@pytest.mark.parametrize(
    ("pos", "expected"),
    [
        ((2.4, 0.0, 1.65), 0.6),  # lateral wall: 3.0 - 2.4 (floor 1.35, ceiling 1.35)
        ((0.0, 0.0, 0.5), 0.2),  # floor: 0.5 - 0.3 (lateral 3.0, ceiling 2.5)
        ((0.6, 0.8, 2.9), 0.1),  # ceiling: 3.0 - 2.9 (lateral 2.0, floor 2.6)
        ((3.0, 4.0, 1.65), -2.0),  # outside the cylinder: 3.0 - 5.0
    ],
)
def test_boundary_margin_branches(pos, expected):
    got = geo.boundary_margin(jnp.array(pos), 3.0, 0.3, 3.0)
    assert got.shape == ()
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_obstacle_risk_inside_outside_inactive():
    # Influence 1.4: d = 0.35 -> 0.75, d = 1.4 -> 0, d = 2.0 -> 0 (clipped), d = -0.1 -> 1.
    surface = jnp.array([0.35, 1.4, 2.0, -0.1])
    all_active = jnp.array([True, True, True, True])
    np.testing.assert_allclose(geo.obstacle_risk(surface, all_active, 1.4), 1.0, atol=1e-6)
    # The penetrating slot inactive: the 0.35 m obstacle decides.
    float_flags = jnp.array([1.0, 1.0, 1.0, 0.0])
    np.testing.assert_allclose(geo.obstacle_risk(surface, float_flags, 1.4), 0.75, atol=1e-6)
    # Only far obstacles active.
    far_only = jnp.array([False, True, True, False])
    np.testing.assert_allclose(geo.obstacle_risk(surface, far_only, 1.4), 0.0, atol=1e-7)
    # None active: 0 even though every slot is close.
    close = jnp.array([0.0, 0.1, 0.2, 0.3])
    assert float(geo.obstacle_risk(close, jnp.zeros(4, bool), 1.4)) == 0.0


def test_boundary_risk_ramp():
    margin = jnp.array([1.0, 0.35, 0.2625, 0.0, -0.5])
    np.testing.assert_allclose(geo.boundary_risk(margin, 0.35), [0, 0, 0.25, 1, 1], atol=1e-6)


def test_explicit_risk_exponent():
    got = geo.explicit_risk(jnp.array([0.5, 0.2, 0.0]), jnp.array([0.3, 0.8, 0.0]), 1.4)
    np.testing.assert_allclose(got, [0.5**1.4, 0.8**1.4, 0.0], rtol=1e-6)


def test_fusion_weight():
    got = geo.fusion_weight(jnp.array([0.5, 1.0, 0.0]), jnp.array([0.4, 0.3, 1.0]), 0.8)
    np.testing.assert_allclose(got, [0.16, 0.24, 0.0], atol=1e-7)


# ---------------------------------------------------------------- action-space mapping


def test_lateral_to_roll_pitch_axes():
    lateral = jnp.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    # +x -> pitch +; +y (left) -> roll -; -x -> pitch -; -y -> roll +.
    expected = [[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]]
    np.testing.assert_array_equal(geo.lateral_to_roll_pitch(lateral), expected)


def test_embed_touches_only_roll_and_pitch():
    residual = jnp.array([[0.1, -0.2], [0.3, 0.4]])
    embedded = geo.embed_roll_pitch(residual)
    assert embedded.shape == (2, 4)
    np.testing.assert_array_equal(embedded[:, [0, 3]], 0.0)
    np.testing.assert_array_equal(embedded[:, 1], residual[:, 0])
    np.testing.assert_array_equal(embedded[:, 2], residual[:, 1])
    # Eq. 22: mu = mu_trk + M(delta) changes thrust and yaw not at all.
    mu_trk = jnp.array([0.07, 0.5, -0.5, 0.9])
    mu = mu_trk + embedded[0]
    np.testing.assert_allclose(mu, [0.07, 0.6, -0.7, 0.9], atol=1e-7)


# ---------------------------------------------------------------- blocking scores


def test_blocking_score_ahead_beats_behind_and_beside():
    target = jnp.array([3.0, 0.0, 0.0])
    obstacle_rel = jnp.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.8, 0.6, 0.0]])
    surface = jnp.full(4, 0.6)  # s = (1.6 - 0.6) / 1.6 = 0.625 for all
    active = jnp.ones(4, bool)
    scores = geo.blocking_scores(obstacle_rel, surface, active, target, INFLUENCE, 1.0)
    # b: ahead 1, behind clip(-1) = 0, beside 0, at 36.87 deg cos = 0.8.
    np.testing.assert_allclose(scores, [0.625, 0.0, 0.0, 0.5], atol=1e-5)
    assert scores[0] > scores[3] > scores[1]
    scores_sq = geo.blocking_scores(obstacle_rel, surface, active, target, INFLUENCE, 2.0)
    np.testing.assert_allclose(scores_sq[3], 0.625 * 0.64, atol=1e-5)
    # Inactive slots score 0 even dead ahead.
    off = geo.blocking_scores(obstacle_rel, surface, jnp.zeros(4), target, INFLUENCE, 1.0)
    np.testing.assert_array_equal(off, 0.0)
    # Out of influence: s = 0.
    far = geo.blocking_scores(obstacle_rel, jnp.full(4, 2.0), active, target, INFLUENCE, 1.0)
    np.testing.assert_array_equal(far, 0.0)


def _three_obstacle_scene():
    # Target on +x. Slot 0 inactive dead ahead and very close; slot 1 beside and close;
    # slot 2 on the target line at d_surf 1.0; slot 3 at 45 deg at d_surf 0.5; slot 4 far.
    diag = 1.0 / math.sqrt(2.0)
    obstacle_rel = jnp.array([[0.3, 0, 0], [0, -0.5, 0], [1.3, 0, 0], [diag, diag, 0], [0, 0, 0]])
    surface = jnp.array([0.05, 0.2, 1.0, 0.5, 9.0])
    active = jnp.array([0.0, 1.0, 1.0, 1.0, 1.0])
    target = jnp.array([4.0, 0.0, 0.5])
    return obstacle_rel, surface, active, target


def test_principal_obstacle_on_three_obstacle_scene():
    obstacle_rel, surface, active, target = _three_obstacle_scene()
    # eta_b = 1: slot 3 q = (1.1 / 1.6) cos 45 = 0.486 > slot 2 q = 0.6 / 1.6 = 0.375.
    scores = geo.blocking_scores(obstacle_rel, surface, active, target, INFLUENCE, 1.0)
    np.testing.assert_allclose(
        scores, [0.0, 0.0, 0.375, 1.1 / 1.6 / math.sqrt(2.0), 0.0], atol=1e-5
    )
    assert int(geo.principal_blocking_obstacle(scores)) == 3
    np.testing.assert_allclose(geo.blocking_intensity(scores), 1.1 / 1.6 / math.sqrt(2.0), 1e-5)
    # eta_b = 2 penalises the off-line obstacle: slot 3 q = 0.6875 * 0.5 = 0.344 < 0.375.
    scores_sq = geo.blocking_scores(obstacle_rel, surface, active, target, INFLUENCE, 2.0)
    assert int(geo.principal_blocking_obstacle(scores_sq)) == 2
    np.testing.assert_allclose(geo.blocking_intensity(scores_sq), 0.375, atol=1e-5)


@pytest.mark.parametrize(
    ("goal", "expected"),
    [
        ((1.0, 0.2), (0.0, 1.0)),  # target a little left -> go left (t2 here)
        ((1.0, -0.2), (0.0, -1.0)),  # mirror: target a little right -> go right (t1)
    ],
)
def test_bypass_tangent_picks_side_toward_target(goal, expected):
    normal = jnp.array([-1.0, 0.0])  # obstacle straight ahead on +x
    got = geo.bypass_tangent(normal, jnp.array(goal))
    np.testing.assert_array_equal(got, expected)


def test_bypass_tangent_general_normal():
    # Obstacle ahead-right: n = -(1, -1)/sqrt2; t1 = (-n_y, n_x) = (-1, -1)/sqrt2.
    normal = jnp.array([-1.0, 1.0]) / math.sqrt(2.0)
    np.testing.assert_allclose(
        geo.bypass_tangent(normal, jnp.array([1.0, 0.0])), [1 / 2**0.5, 1 / 2**0.5], 1e-6
    )
    np.testing.assert_allclose(
        geo.bypass_tangent(normal, jnp.array([-1.0, 0.0])), [-1 / 2**0.5, -1 / 2**0.5], 1e-6
    )


# ---------------------------------------------------------------- teacher


def _reference_teacher(obstacle_rel, surface, active, target, center, margin, eta, eps=1e-6):
    """Slow per-sample Python transcription of the documented composition."""
    g = np.asarray(target[:2], float)
    g = g / (np.linalg.norm(g) + eps)
    best_k, best_q = None, 0.0
    for k in range(len(surface)):
        if active[k] <= 0.5:
            continue
        p = np.asarray(obstacle_rel[k][:2], float)
        p_hat = p / (np.linalg.norm(p) + eps)
        s = min(max((INFLUENCE - surface[k]) / INFLUENCE, 0.0), 1.0)
        b = min(max(float(p_hat @ g), 0.0), 1.0)
        q = s * b**eta
        if q > best_q:
            best_k, best_q = k, q
    lateral = np.zeros(2)
    if best_k is not None:
        p = np.asarray(obstacle_rel[best_k][:2], float)
        n = -p / (np.linalg.norm(p) + eps)
        t1, t2 = np.array([-n[1], n[0]]), np.array([n[1], -n[0]])
        t = t1 if t1 @ g >= t2 @ g else t2
        s = min(max((INFLUENCE - surface[best_k]) / INFLUENCE, 0.0), 1.0)
        lateral += s * t + s**2 * n
    c = np.asarray(center[:2], float)
    r_bnd = min(max((BOUNDARY_INFLUENCE - margin) / BOUNDARY_INFLUENCE, 0.0), 1.0)
    lateral += r_bnd * c / (np.linalg.norm(c) + eps)
    lateral *= MAX_NORM
    norm = np.linalg.norm(lateral)
    if norm > MAX_NORM:
        lateral *= MAX_NORM / norm
    return np.array([-lateral[1], lateral[0]])


def _random_scenes(key, count, slots=5):
    keys = jax.random.split(key, 6)
    obstacle_rel = jax.random.uniform(keys[0], (count, slots, 3), minval=-2.5, maxval=2.5)
    surface = jax.random.uniform(keys[1], (count, slots), minval=-0.1, maxval=2.5)
    active = jax.random.bernoulli(keys[2], 0.8, (count, slots)).astype(jnp.float32)
    target = jax.random.uniform(keys[3], (count, 3), minval=-4.0, maxval=4.0)
    center = jax.random.uniform(keys[4], (count, 3), minval=-3.0, maxval=3.0)
    margin = jax.random.uniform(keys[5], (count,), minval=-0.1, maxval=1.0)
    return obstacle_rel, surface, active, target, center, margin


def test_teacher_norm_bounded_random():
    scenes = _random_scenes(jax.random.PRNGKey(0), 1000)
    out = jax.jit(teacher)(*scenes)
    assert out.shape == (1000, 2)
    assert bool(jnp.all(jnp.isfinite(out)))
    norms = np.linalg.norm(np.asarray(out), axis=-1)
    assert norms.max() <= MAX_NORM * (1 + 1e-5)
    # The draws are dense enough that the truncation is exercised, not just never reached.
    assert (norms > MAX_NORM * 0.999).sum() > 50


def test_teacher_matches_python_reference():
    scenes = _random_scenes(jax.random.PRNGKey(1), 200)
    for eta in (1.0, 2.0):
        out = np.asarray(teacher(*scenes, blocking_weight=eta))
        arrays = [np.asarray(a, float) for a in scenes]
        for i in range(200):
            expected = _reference_teacher(*(a[i] for a in arrays), eta=eta)
            np.testing.assert_allclose(out[i], expected, atol=2e-6)


def test_teacher_bypasses_toward_target_side():
    # Obstacle straight ahead on +x (axis 0.8 m away, radius 0.3: d_surf 0.45), target
    # slightly left (+y). Expect: bypass left (+y) -> roll negative; the normal term pushes
    # back (-x) -> pitch negative, smaller than the roll.
    obstacle_rel = [[0.8, 0.0, 0.0], [0.0, 0.0, 0.0]]
    surface = [0.45, 9.0]
    active = [1.0, 0.0]
    target = [3.0, 0.3, 0.2]
    center = [-1.0, 0.0, 0.0]
    roll, pitch = np.asarray(teacher(obstacle_rel, surface, active, target, center, 1.5))
    s = (1.6 - 0.45) / 1.6
    np.testing.assert_allclose([roll, pitch], [-MAX_NORM * s, -MAX_NORM * s**2], atol=1e-6)
    assert roll < 0 and abs(roll) > abs(pitch)
    # Mirror: target slightly right -> bypass right -> roll positive.
    roll_m, pitch_m = np.asarray(
        teacher(obstacle_rel, surface, active, [3.0, -0.3, 0.2], center, 1.5)
    )
    np.testing.assert_allclose([roll_m, pitch_m], [MAX_NORM * s, -MAX_NORM * s**2], atol=1e-6)


def test_teacher_truncates_when_touching():
    # d_surf <= 0 -> s = 1: lateral = 0.22 (t + n), |t + n| = sqrt 2 -> truncated to 0.22.
    out = np.asarray(teacher([[0.3, 0.0]], [0.0], [1.0], [2.0, 0.5], [1.0, 0.0], 2.0))
    np.testing.assert_allclose(out, MAX_NORM / math.sqrt(2.0) * np.array([-1.0, -1.0]), 1e-5)


def test_teacher_zero_obstacle_terms_when_nothing_near():
    obstacle_rel = [[2.5, 0.0, 0.0], [0.4, 0.0, 0.0], [-0.4, 0.0, 0.0], [0.0, 0.4, 0.0]]
    target = [3.0, 0.0, 0.0]
    center = [0.0, 2.0, 0.0]
    # Slot 0 ahead beyond influence; slot 1 ahead and close but inactive; slot 2 close but
    # behind; slot 3 close but beside: no positive blocking score anywhere.
    surface = [2.0, 0.05, 0.05, 0.05]
    active = [1.0, 0.0, 1.0, 1.0]
    far_from_wall = teacher(obstacle_rel, surface, active, target, center, 1.0)
    np.testing.assert_array_equal(far_from_wall, [0.0, 0.0])
    # Near the wall only the boundary guidance remains: margin 0.175 -> r_bnd 0.5, towards
    # the centre (+y) -> roll = -0.22 * 0.5.
    near_wall = teacher(obstacle_rel, surface, active, target, center, 0.175)
    np.testing.assert_allclose(near_wall, [-MAX_NORM * 0.5, 0.0], atol=1e-6)


# ---------------------------------------------------------------- blocking reward


def test_blocking_reward_positive_parts_and_gate():
    block_now = jnp.array([0.5, 0.5, 0.5, 0.05, 0.5])
    block_next = jnp.array([0.3, 0.7, 0.3, 0.0, 0.7])
    dist_now = jnp.array([2.0, 2.0, 2.0, 2.0, 2.0])
    dist_next = jnp.array([1.9, 1.9, 2.1, 1.5, 2.2])
    got = geo.blocking_improvement_reward(
        block_now, block_next, dist_now, dist_next, 0.35, 0.20, 0.1
    )
    expected = [
        0.35 * 0.2 + 0.20 * 0.1,  # both improve
        0.20 * 0.1,  # blockage grew: only progress counts
        0.35 * 0.2,  # moved away: only the blocking drop counts
        0.0,  # B_t = 0.05 below the threshold: gated off despite both improving
        0.0,  # both got worse: never negative
    ]
    np.testing.assert_allclose(got, expected, atol=1e-7)


# ---------------------------------------------------------------- jit / vmap / batch dims


@functools.cache
def _batched_cases():
    """(name, fn, args) with leading batch dims [2, 3] on every array argument."""
    ks = jax.random.split(jax.random.PRNGKey(7), 8)
    lead = (2, 3)
    obstacle_rel = jax.random.uniform(ks[0], (*lead, 5, 3), minval=-2.0, maxval=2.0)
    radius = jax.random.uniform(ks[1], (*lead, 5), minval=0.22, maxval=0.36)
    surface = geo.obstacle_surface_distance(obstacle_rel, radius, 0.05)
    active = jax.random.bernoulli(ks[2], 0.7, (*lead, 5))
    target = jax.random.uniform(ks[3], (*lead, 3), minval=-3.0, maxval=3.0)
    center = jax.random.uniform(ks[4], (*lead, 3), minval=-3.0, maxval=3.0)
    pos = jax.random.uniform(ks[5], (*lead, 3), minval=-2.5, maxval=2.5) + jnp.array([0, 0, 1.6])
    margin = geo.boundary_margin(pos, 3.0, 0.3, 3.0)
    scalar = jax.random.uniform(ks[6], (4, *lead))
    pair = jax.random.normal(ks[7], (*lead, 2))
    scores = geo.blocking_scores(obstacle_rel, surface, active, target, INFLUENCE, 1.0)
    return [
        ("surface", lambda r, m: geo.obstacle_surface_distance(r, m, 0.05), (obstacle_rel, radius)),
        ("margin", lambda p: geo.boundary_margin(p, 3.0, 0.3, 3.0), (pos,)),
        ("obs_risk", lambda d, a: geo.obstacle_risk(d, a, 1.4), (surface, active)),
        ("bnd_risk", lambda m: geo.boundary_risk(m, 0.35), (margin,)),
        ("risk", lambda a, b: geo.explicit_risk(a, b, 1.4), (scalar[0], scalar[1])),
        ("fusion", lambda g, r: geo.fusion_weight(g, r, 1.0), (scalar[0], scalar[1])),
        ("roll_pitch", geo.lateral_to_roll_pitch, (pair,)),
        ("embed", geo.embed_roll_pitch, (pair,)),
        (
            "scores",
            lambda o, d, a, t: geo.blocking_scores(o, d, a, t, INFLUENCE, 1.0),
            (obstacle_rel, surface, active, target),
        ),
        ("intensity", geo.blocking_intensity, (scores,)),
        ("principal", geo.principal_blocking_obstacle, (scores,)),
        ("tangent", geo.bypass_tangent, (pair, target[..., :2])),
        ("teacher", teacher, (obstacle_rel, surface, active, target, center, margin)),
        (
            "blk_reward",
            lambda a, b, c, d: geo.blocking_improvement_reward(a, b, c, d, 0.35, 0.2, 0.1),
            tuple(scalar),
        ),
    ]


CASE_NAMES = (
    "surface", "margin", "obs_risk", "bnd_risk", "risk", "fusion", "roll_pitch", "embed",
    "scores", "intensity", "principal", "tangent", "teacher", "blk_reward",
)  # fmt: skip


def test_every_public_function_has_a_batch_case():
    assert tuple(name for name, _, _ in _batched_cases()) == CASE_NAMES
    functions = {
        name
        for name, value in vars(geo).items()
        if callable(value) and not name.startswith("_") and value.__module__ == geo.__name__
    }
    assert len(functions) == len(CASE_NAMES)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_jit_vmap_and_batch_dims_agree(name):
    _, fn, args = next(case for case in _batched_cases() if case[0] == name)
    batched = fn(*args)
    assert batched.shape[:2] == (2, 3), name
    jitted = jax.jit(fn)(*args)
    np.testing.assert_allclose(jitted, batched, atol=1e-6, err_msg=name)
    double_vmap = jax.vmap(jax.vmap(fn))(*args)
    np.testing.assert_allclose(double_vmap, batched, atol=1e-6, err_msg=name)
    # Sample by sample through a jitted single-element call, no batch dims at all.
    single = jax.jit(fn)
    for i in range(2):
        for j in range(3):
            one = single(*(a[i, j] for a in args))
            np.testing.assert_allclose(one, batched[i, j], atol=1e-6, err_msg=name)


def test_gradients_finite_at_degenerate_inputs():
    # Zero-length vectors (UAV exactly on an axis point, target on top of the UAV) must not
    # poison gradients with NaN.
    def loss(obstacle_rel, target):
        surface = geo.obstacle_surface_distance(obstacle_rel, jnp.array([0.3]), 0.05)
        return jnp.sum(teacher(obstacle_rel, surface, jnp.array([1.0]), target, target, 0.0))

    grads = jax.grad(loss, argnums=(0, 1))(jnp.zeros((1, 3)), jnp.zeros(3))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
