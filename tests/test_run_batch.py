"""Run batches (docs/training.md "Run batches"): which configs share a batch (`batch_key`), a
member's training equals the same run trained alone with the same key, for a seed, a noise and
an ablation member, and its evaluation in the batch's one program equals its own alone, on the
real pursuit env at toy sizes."""

import dataclasses

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import numpy as np
import pytest
from evaluation_rows import assert_rows_close
from tinytrain import BATCH, SHARED_PROGRAMS, assert_close_trees, tiny_config, tiny_trainer

from tasrp.algos.tasrp import tasrp_metric_names
from tasrp.config import (
    ABLATION_FLAGS,
    EvalConfig,
    TasrpConfig,
    batch_config,
    batch_key,
)
from tasrp.training.evaluate import evaluate_policies
from tasrp.training.train import (
    MemberPolicy,
    Trainer,
    seed_key,
    traced_settings,
)

ITERATIONS = 2  # a chunk, as tests/test_train_loop.py's (one compiled program)
TASRP_FAMILY = tuple(ABLATION_FLAGS)
# The toy config and its one Trainer, shared with tests/test_train_loop.py: tests/tinytrain.py.
pytestmark = SHARED_PROGRAMS


def test_the_tasrp_family_noise_and_seeds_share_one_batch_key():
    members = [tiny_config(name, seed=seed) for name in TASRP_FAMILY for seed in (0, 1, 2)]
    members += [tiny_config("tasrp", "noisy", seed) for seed in (0, 1, 2)]
    assert len({batch_key(config) for config in members}) == 1
    # Each member keeps its own identity.
    assert len({config.config_hash() for config in members}) == len(members) == 21
    assert batch_config(members[4]) == batch_config(tiny_config())
    mappo = [tiny_config("mappo", noise, seed) for noise in ("clean", "noisy") for seed in (0, 1)]
    assert len({batch_key(config) for config in mappo}) == 1
    assert batch_key(mappo[0]) != batch_key(tiny_config())
    assert batch_key(tiny_config("happo")) not in {batch_key(mappo[0]), batch_key(tiny_config())}
    assert batch_key(tiny_config(num_envs=8)) != batch_key(tiny_config())
    # Other noise stds are traced too; an untraced env field is not.
    quieter = dataclasses.replace(
        tiny_config("tasrp", "noisy"),
        env=tiny_config("tasrp", "noisy").env.replace(noise_position_std=0.01),
    )
    assert batch_key(quieter) == batch_key(tiny_config())
    longer = tiny_config().env.replace(episode_actions=7)
    assert batch_key(dataclasses.replace(tiny_config(), env=longer)) != batch_key(tiny_config())


def test_traced_settings_hold_the_noise_stds_and_the_switches():
    clean, noisy = traced_settings(tiny_config()), traced_settings(tiny_config("tasrp", "noisy"))
    np.testing.assert_array_equal(clean.noise_std, np.zeros(4, np.float32))
    np.testing.assert_allclose(noisy.noise_std, [0.05, 0.03, 0.02, 0.03], rtol=1e-6)
    switches = traced_settings(tiny_config("tasrp-no-residual")).switches
    assert [float(v) for v in switches] == [0.0, 1.0, 0.0, 1.0]


def same_tree(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


@pytest.fixture(scope="module")
def trainer():
    return tiny_trainer()


MEMBERS = (
    tiny_config("tasrp", seed=1),  # a seed member
    tiny_config("tasrp", "noisy", seed=1),  # a noise member (same key as the seed member)
    tiny_config("tasrp-no-residual", seed=2),  # ablation members
    tiny_config("tasrp-no-cost", seed=3),
)
assert len(MEMBERS) == BATCH  # tests/test_train_loop.py's seed batches: one program


@pytest.fixture(scope="module")
def batch_run(trainer):
    state = trainer.init_batch(list(MEMBERS))
    return trainer.run_chunk_batch(state, ITERATIONS)


def test_a_batch_member_trains_as_the_same_run_alone(trainer, batch_run):
    batch, metrics = batch_run
    assert metrics["learner"]["actor_loss"].shape == (len(MEMBERS), ITERATIONS)
    members = Trainer.member_states(batch)
    for index, config in enumerate(MEMBERS):
        alone, alone_metrics = trainer.run_chunk_batch(trainer.init_batch([config]), ITERATIONS)
        (alone,) = Trainer.member_states(alone)
        assert int(alone.iteration) == ITERATIONS
        assert_close_trees(members[index], alone, f"member {index} ({config.algorithm})")
        mine = trainer.member_metrics(metrics, index, config)
        # The loss is a mean of terms of order 1 (standardised advantages times ratios near 1)
        # that nearly cancel (|loss| ~ 1e-4), so its rounding is absolute, on their scale.
        np.testing.assert_allclose(
            mine["learner"]["actor_loss"],
            trainer.member_metrics(alone_metrics, 0, config)["learner"]["actor_loss"],
            rtol=1e-4,
            atol=1e-5,
        )
    # The noise member starts from the seed member's layouts (same key) with noisy
    # observations of them.
    seed, noisy, *_ = Trainer.member_states(trainer.init_batch(list(MEMBERS)))
    np.testing.assert_array_equal(seed.env_state.info["uav_pos"], noisy.env_state.info["uav_pos"])
    assert not np.array_equal(seed.env_state.obs, noisy.env_state.obs)


def test_a_single_run_of_an_ablation_equals_its_batch_of_one(trainer, batch_run):
    """The single-run path (its own Trainer, unbatched) is the same program as a member."""
    config = MEMBERS[2]
    own = Trainer(config)
    alone, metrics = own.run_chunk(own.init(seed_key(config.seed)), ITERATIONS)
    member = Trainer.member_states(batch_run[0])[2]
    assert_close_trees(member, alone, "tasrp-no-residual alone")
    assert set(metrics["learner"]) == set(tasrp_metric_names(config.tasrp))


def test_members_report_their_own_metric_names_and_switched_off_parts_stay(trainer, batch_run):
    batch, metrics = batch_run
    members = Trainer.member_states(batch)
    start = trainer.init_batch(list(MEMBERS))
    for index, config in enumerate(MEMBERS):
        mine = trainer.member_metrics(metrics, index, config)
        assert set(mine["learner"]) == set(tasrp_metric_names(config.tasrp))
        curve_names = {name for _, name, _ in trainer.curve_rows(mine)}
        family_only = set(tasrp_metric_names(TasrpConfig())) - set(mine["learner"])
        assert curve_names and not curve_names & family_only
    initial = Trainer.member_states(start)
    # tasrp-no-residual: the safety and gate heads never move; tasrp: they do.
    for head in ("safety", "gate"):
        before, after = (s.learner.actor_params["params"][head] for s in (initial[2], members[2]))
        assert same_tree(before, after)
        moved = initial[0].learner.actor_params["params"][head]["kernel"]
        assert not np.array_equal(moved, members[0].learner.actor_params["params"][head]["kernel"])
    # tasrp-no-cost: lambda_c stays 0 and the cost critic never moves.
    assert float(members[3].learner.lagrange) == 0.0
    assert same_tree(
        initial[3].learner.critic_params["cost"], members[3].learner.critic_params["cost"]
    )
    assert not np.array_equal(
        jax.tree_util.tree_leaves(initial[0].learner.critic_params["cost"])[0],
        jax.tree_util.tree_leaves(members[0].learner.critic_params["cost"])[0],
    )


def test_a_config_of_another_batch_is_refused(trainer):
    with pytest.raises(ValueError, match="batch_key differs"):
        trainer.init_batch([tiny_config(), tiny_config("mappo")])


def evaluated_config(algorithm, noise="clean"):
    """A tiny member whose evaluation is 2 rounds x 4 instances of the gate scenario."""
    return dataclasses.replace(
        tiny_config(algorithm, noise, seed=1),
        eval=EvalConfig(scenarios=("gate",), rounds=2, instances=4),
    )


def test_a_batch_evaluates_in_one_program_as_each_member_alone(trainer, batch_run):
    """Members of different noise and switches evaluated together, as the job evaluates a
    batch (one vmapped program, `trainer.member_policy_apply`), get the rows and trajectory
    each gets alone (a batch of one); the noise and the
    switches still act."""
    state = Trainer.member_states(batch_run[0])[0]
    params = Trainer.policy_params(state)
    heads = params.actor_params["params"]
    # A saturated residual and an open gate: the switches change the actions.
    loud = {**heads, "safety": {**heads["safety"], "kernel": heads["safety"]["kernel"] * 1e3},
            "gate": {**heads["gate"], "bias": heads["gate"]["bias"] + 10.0}}
    params = params._replace(actor_params={"params": loud})
    configs = [evaluated_config("tasrp"), evaluated_config("tasrp", "noisy"),
               evaluated_config("tasrp-no-gate"), evaluated_config("tasrp-no-residual")]
    members = [MemberPolicy(params, traced_settings(config).switches) for config in configs]
    together = evaluate_policies(configs, members, trainer.member_policy_apply)
    alone = [
        evaluate_policies([config], [member], trainer.member_policy_apply)[0]
        for config, member in zip(configs, members, strict=True)
    ]
    for config, got, want in zip(configs, together, alone, strict=True):
        assert_rows_close(got.rows, want.rows, f"{config.algorithm} {config.env.noise}")
        for key in ("uav_pos", "target_pos"):
            np.testing.assert_allclose(getattr(got.trajectories["gate"], key),
                                       getattr(want.trajectories["gate"], key),
                                       rtol=1e-5, atol=1e-6)
    returns = [[row.mean_return for row in result.rows] for result in together]
    assert returns[0] != pytest.approx(returns[1], rel=1e-3)  # the noisy member sees noise
    # The residual acts with the gate open (no-gate), not without the residual branch.
    assert returns[2] != pytest.approx(returns[3], rel=1e-3)
    with pytest.raises(ValueError, match="share env dynamics and protocol"):
        evaluate_policies([configs[0], tiny_config()], members[:2], trainer.member_policy_apply)
