"""Evaluation protocol: the per-episode reduction on planted step sequences, the per-round
metrics by hand, the key derivation, and the compiled rollout against a step-by-step
reference on the real pursuit env (tiny sizes: 2 rounds x 8 instances, 40 actions)."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from evaluation_rows import assert_rows_close

from tasrp.algos import build_algorithm
from tasrp.algos.rollout import init_normalizers
from tasrp.config import make_run_config
from tasrp.env import PursuitEnv
from tasrp.training.episode_stats import EpisodeStats, StepOutcome, episode_stats, round_metrics
from tasrp.training.evaluate import (
    ScenarioEvaluator,
    evaluate_policies,
    evaluate_policy,
    round_keys,
)
from tasrp.training.train import PolicyParams, make_policy_apply
from tasrp.trajectory import load_trajectory, save_trajectory

DT = 0.02  # seconds per action (0.01 s x 2 physics steps)
T = 8  # planted sequence length
HORIZON, ROUNDS, INSTANCES = 40, 2, 8
CLIMB = jnp.array([0.6, 0.0, 0.0, 0.0])  # extra thrust: some UAVs hit the ceiling in 40 steps


def planted(done_at, captured=(), crash_obstacle=False, crash_boundary=False,
            collision=False, reward=1.0, cost=0.5, after=np.nan):
    """A [T] step sequence ending (done) at 1-based step `done_at`, the failure flags set on
    that step, captures on the 1-based steps in `captured`; every step after the end is
    garbage (captured, all flags, reward/cost `after`) that must be ignored."""
    step = np.arange(1, T + 1)
    end = step == done_at
    past = step > done_at
    return StepOutcome(
        done=jnp.asarray(end | past),
        captured=jnp.asarray(np.isin(step, captured) | past),
        crash_obstacle=jnp.asarray((end & crash_obstacle) | past),
        crash_boundary=jnp.asarray((end & crash_boundary) | past),
        collision_uav=jnp.asarray((end & collision) | past),
        reward=jnp.asarray(np.where(past, after, reward), jnp.float32),
        cost=jnp.asarray(np.where(past, after, cost), jnp.float32),
    )


def test_capture_then_crash_is_a_success_and_a_crash():
    stats = episode_stats(planted(6, captured=(3, 4), crash_obstacle=True))
    assert bool(stats.finished) and int(stats.length) == 6
    assert bool(stats.captured_any) and int(stats.first_capture) == 3
    assert int(stats.captured_steps) == 2
    assert bool(stats.crash_obstacle)
    assert not bool(stats.crash_boundary) and not bool(stats.collision_uav)
    # NaN rewards after the end stay out: 6 steps of 1.0 and 0.5.
    assert float(stats.return_) == 6.0 and float(stats.cost) == 3.0


def test_truncation_is_neither_crash_nor_success_and_collision_is_recorded():
    truncated = episode_stats(planted(T))
    assert int(truncated.length) == T and not bool(truncated.captured_any)
    assert int(truncated.first_capture) == -1
    assert not (truncated.crash_obstacle | truncated.crash_boundary | truncated.collision_uav)
    collided = episode_stats(planted(2, captured=(2,), collision=True, reward=-1.0))
    assert bool(collided.collision_uav) and not bool(collided.crash_boundary)
    assert int(collided.first_capture) == 2 and int(collided.captured_steps) == 1
    assert float(collided.return_) == -2.0


def stack(episodes):
    return EpisodeStats(*(np.stack(leaves) for leaves in zip(*episodes, strict=True)))


def test_round_metrics_by_hand():
    episodes = [
        episode_stats(planted(6, captured=(3, 4), crash_obstacle=True)),  # success + crash
        episode_stats(planted(T, captured=(5,))),  # success, truncated
        episode_stats(planted(2, collision=True, crash_boundary=True, reward=-1.0)),
        episode_stats(planted(T, reward=0.0, cost=0.0)),  # nothing happens
    ]
    metrics = round_metrics(stack(jax.device_get(episodes)), DT)
    assert metrics["instances"] == 4
    assert metrics["success_rate"] == 0.5
    assert metrics["obstacle_crash_rate"] == 0.25 and metrics["boundary_crash_rate"] == 0.25
    assert metrics["inter_uav_collisions"] == 1
    # First captures after 3 and 5 actions: (3 + 5) / 2 x 0.02 s.
    assert metrics["time_to_first_capture"] == pytest.approx(4 * DT)
    assert metrics["captured_share"] == pytest.approx((2 / 6 + 1 / 8 + 0 + 0) / 4)
    assert metrics["mean_return"] == pytest.approx((6 + 8 - 2 + 0) / 4)
    assert metrics["mean_cost"] == pytest.approx((3 + 4 + 1 + 0) / 4)
    assert metrics["extras"]["failure_rate"] == 0.5
    assert metrics["extras"]["truncation_rate"] == 0.5
    assert metrics["extras"]["mean_length_s"] == pytest.approx((6 + 8 + 2 + 8) / 4 * DT)


def test_no_capture_gives_nan_time_to_capture_stored_as_none():
    metrics = round_metrics(stack(jax.device_get([episode_stats(planted(T))] * 2)), DT)
    assert math.isnan(metrics["time_to_first_capture"])
    from tasrp.contract import EvaluationRow

    row = EvaluationRow(scenario="gate", round=0, **metrics)
    assert row.time_to_first_capture is None and row.success_rate == 0.0


def test_round_keys_follow_the_documented_derivation():
    keys = np.asarray(round_keys(7, "gate", 3))
    base = jax.random.fold_in(jax.random.PRNGKey(7), 2)  # gate is validation scenario 3
    expected = [np.asarray(jax.random.fold_in(base, r)) for r in range(3)]
    np.testing.assert_array_equal(keys, np.stack(expected))
    assert len({tuple(k) for k in keys}) == 3
    other = np.asarray(round_keys(7, "random", 3))
    assert not any(np.array_equal(a, b) for a in keys for b in other)


# ----------------------------------------------------------------- the compiled rollout


def config(**eval_overrides):
    return make_run_config(
        "mappo",
        env={"episode_actions": HORIZON},
        train={"num_envs": 4, "rollout_length": 4, "num_minibatches": 2,
               "total_env_steps": 16, "hidden_sizes": [16, 16]},
        eval={"rounds": ROUNDS, "instances": INSTANCES, "scenarios": ["gate"], **eval_overrides},
    )


CONFIG = config()


def climbing_policy(base):
    """The MAPPO mean action plus extra thrust (so that episodes end in different ways)."""

    def apply(params, obs):
        return base(params, obs) + CLIMB

    return apply


@pytest.fixture(scope="module")
def policy():
    learner = build_algorithm(CONFIG).init(jax.random.PRNGKey(1), 55, 57 + 2)
    params = PolicyParams(learner.actor_params, init_normalizers(55, 57).obs)
    return params, climbing_policy(make_policy_apply(CONFIG))


@pytest.fixture(scope="module")
def evaluated(policy):
    params, apply = policy
    evaluator = ScenarioEvaluator(CONFIG, apply)
    stats, path, initial = evaluator.episodes("gate", params)
    return evaluator, stats, path, initial, evaluate_policy(CONFIG, params, apply)


def reference_episode(env, state, step, params, apply):
    """One episode stepped from Python with the scenario's own env, statistics by hand."""
    stats = dict(length=0, first_capture=-1, captured_steps=0, return_=0.0, cost=0.0)
    positions = [np.asarray(state.info["uav_pos"])]
    while True:
        state, _ = step(state, apply(params, state.obs))
        stats["length"] += 1
        positions.append(np.asarray(state.info["uav_pos"]))
        if bool(state.info["captured"]):
            stats["captured_steps"] += 1
            if stats["first_capture"] < 0:
                stats["first_capture"] = stats["length"]
        stats["return_"] += float(np.mean(state.reward))
        stats["cost"] += float(np.mean(state.info["cost"]))
        if bool(state.done):
            for flag in ("crash_obstacle", "crash_boundary", "collision_uav"):
                stats[flag] = bool(state.info[flag])
            return stats, np.stack(positions)


def test_batched_rollout_matches_a_step_by_step_reference(policy, evaluated):
    params, apply = policy
    _, stats, path, initial, _ = evaluated
    lengths = stats.length[0]
    assert (lengths < HORIZON).any() and (lengths == HORIZON).any()  # both endings present
    env = PursuitEnv(CONFIG.env.replace(scenario="gate"))
    step, act = jax.jit(env.transition), jax.jit(apply)
    checked = [0, *np.flatnonzero(lengths < HORIZON)[:2], *np.flatnonzero(lengths == HORIZON)[:1]]
    for i in checked:
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], initial)
        expected, positions = reference_episode(env, one, step, params, act)
        for name in ("length", "first_capture", "captured_steps", "crash_obstacle",
                     "crash_boundary", "collision_uav"):
            assert getattr(stats, name)[0, i] == expected[name], (i, name)
        assert stats.return_[0, i] == pytest.approx(expected["return_"], rel=1e-5, abs=1e-5)
        assert stats.cost[0, i] == pytest.approx(expected["cost"], rel=1e-5, abs=1e-5)
        if i == 0:
            np.testing.assert_allclose(path["uav_pos"][: len(positions)], positions, atol=1e-5)


def test_one_reset_for_every_scenario_equals_the_forced_scenarios_own(evaluated):
    _, _, _, initial, _ = evaluated  # gate, from the reset compiled once for all scenarios
    env = PursuitEnv(CONFIG.env.replace(scenario="gate"))
    instance_keys = jax.vmap(lambda key: jax.random.split(key, INSTANCES))(
        round_keys(CONFIG.eval.seed, "gate", ROUNDS)
    )
    forced = jax.jit(jax.vmap(env.reset))(instance_keys.reshape(ROUNDS * INSTANCES, -1))
    for got, want in zip(jax.tree.leaves(initial), jax.tree.leaves(forced), strict=True):
        np.testing.assert_array_equal(got, want)


def test_rounds_draw_different_layouts_of_the_forced_scenario(evaluated):
    _, _, _, initial, _ = evaluated
    obstacles = np.asarray(initial.info["obstacles"]).reshape(ROUNDS, INSTANCES, 5, 5)
    for i in range(INSTANCES):
        for j in range(INSTANCES):
            assert not np.allclose(obstacles[0, i], obstacles[1, j])
    assert np.asarray(initial.info["layout_gate"]).all()
    assert not np.asarray(initial.info["layout_blocking"]).any()


def test_rows_cover_every_round_with_the_protocol_instances(evaluated):
    _, stats, _, _, result = evaluated
    assert [(r.scenario, r.round) for r in result.rows] == [("gate", 0), ("gate", 1)]
    for row, lengths, boundary in zip(result.rows, stats.length, stats.crash_boundary,
                                      strict=True):
        assert row.instances == INSTANCES
        assert row.boundary_crash_rate == pytest.approx(boundary.mean())
        assert row.extras["mean_length_s"] == pytest.approx(lengths.mean() * DT)
    assert set(result.trajectories) == {"gate"}


def test_same_policy_and_seed_give_identical_metrics_and_another_seed_does_not(
    policy, evaluated
):
    params, _ = policy
    result = evaluated[-1]
    # A separately built policy function: the rollout compiles again.
    again = evaluate_policy(CONFIG, params, climbing_policy(make_policy_apply(CONFIG)))
    assert again.rows == result.rows
    np.testing.assert_array_equal(again.trajectories["gate"].uav_pos,
                                  result.trajectories["gate"].uav_pos)
    reseeded = dataclasses.replace(CONFIG, eval=dataclasses.replace(CONFIG.eval, seed=11))
    other = ScenarioEvaluator(reseeded, policy[1])
    moved = np.asarray(other.initial_states("gate").info["obstacles"])
    assert not np.allclose(moved, np.asarray(evaluated[3].info["obstacles"]))


def test_runs_differing_in_seed_are_evaluated_in_one_program_as_each_alone(policy, evaluated):
    params, apply = policy
    learner = build_algorithm(CONFIG).init(jax.random.PRNGKey(2), 55, 57 + 2)
    other = PolicyParams(learner.actor_params, init_normalizers(55, 57).obs)
    group = evaluate_policies([CONFIG, CONFIG], [params, other], apply)
    alone = [evaluated[-1], evaluate_policy(CONFIG, other, apply)]
    assert alone[0].rows != alone[1].rows  # two policies that fly differently
    for together, by_itself in zip(group, alone, strict=True):
        assert_rows_close(together.rows, by_itself.rows, "member")
        # 40 steps carry the batch's matmul rounding to about 1e-5 m (0.1 mm allowed).
        for key in ("uav_pos", "target_pos"):
            np.testing.assert_allclose(getattr(together.trajectories["gate"], key),
                                       getattr(by_itself.trajectories["gate"], key),
                                       rtol=0, atol=1e-4)


def test_trajectory_file_round_trip_without_pickle(evaluated, tmp_path):
    _, stats, _, initial, result = evaluated
    trajectory = result.trajectories["gate"]
    points = int(stats.length[0, 0]) + 1
    assert trajectory.uav_pos.shape == (points, 2, 3)
    assert trajectory.target_pos.shape == (points, 3)
    assert trajectory.obstacles.shape == (5, 5)
    np.testing.assert_allclose(trajectory.uav_pos[0], np.asarray(initial.info["uav_pos"][0]))
    np.testing.assert_allclose(trajectory.obstacles, np.asarray(initial.info["obstacles"][0]))
    path = save_trajectory(tmp_path / "trajectory-gate.npz", trajectory)
    with np.load(path, allow_pickle=False) as data:
        assert {"uav", "target", "obstacles", "scenario"} <= set(data.files)
        assert data["uav"].shape == (points, 2, 3) and str(data["scenario"]) == "gate"
    loaded = load_trajectory(path)
    np.testing.assert_array_equal(loaded.uav_pos, trajectory.uav_pos)
    np.testing.assert_array_equal(loaded.target_pos, trajectory.target_pos)
    assert (loaded.scenario, loaded.outcome, loaded.captured) == (
        "gate", trajectory.outcome, trajectory.captured)
    flags = {name: bool(getattr(stats, name)[0, 0])
             for name in ("collision_uav", "crash_obstacle", "crash_boundary")}
    expected = next((label for name, label in zip(flags, ("collision", "obstacle", "boundary"),
                                                   strict=True) if flags[name]), "truncated")
    assert loaded.outcome == expected


def test_cpu_pieces_give_every_episode_its_own_statistics(policy, evaluated, monkeypatch):
    """On the CPU a scenario's 16 episodes run in two pieces of 8 (the cap lowered from 256;
    one more compiled shape a program): each episode's outcome, length and captures, in
    order, are those of the one program over all 16, its return and cost and env 0's path
    equal up to the summation order of a smaller batch, for a single policy and for a group
    of two."""
    params, apply = policy
    _, stats, path, _, _ = evaluated
    learner = build_algorithm(CONFIG).init(jax.random.PRNGKey(2), 55, 57 + 2)
    other = PolicyParams(learner.actor_params, init_normalizers(55, 57).obs)
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), params, other)
    clean = jnp.zeros((2, 4))
    whole_group, _ = ScenarioEvaluator(CONFIG, apply).group_episodes("gate", stacked, clean)
    monkeypatch.setattr("tasrp.training.evaluate.CPU_ROLLOUT_EPISODES", 8)
    pieced = ScenarioEvaluator(CONFIG, apply)
    stats_8, path_8, _ = pieced.episodes("gate", params)
    group_8, _ = pieced.group_episodes("gate", stacked, clean)
    assert not np.all(stats.length[0] == stats.length[1])  # the two pieces differ
    for got, want in [((stats_8, path_8), (stats, path)), *zip(group_8, whole_group, strict=True)]:
        for name in EpisodeStats._fields:
            if name in ("return_", "cost"):
                np.testing.assert_allclose(getattr(got[0], name), getattr(want[0], name),
                                           rtol=1e-5, atol=1e-5, err_msg=name)
            else:
                np.testing.assert_array_equal(getattr(got[0], name), getattr(want[0], name),
                                              name)
        np.testing.assert_allclose(got[1]["uav_pos"], want[1]["uav_pos"], atol=1e-5)
