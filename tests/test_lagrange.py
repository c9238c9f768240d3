"""The cost the constraint sees (EpCost: the mean team cost of the episodes that finished in the
rollout), the Lagrange step of Eq. 37 on it, MACPO's constraint value from it, the rollout's
finished-episode tally on a scripted environment, and the curves that record it."""

from typing import Any, NamedTuple

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import jax
import jax.numpy as jnp
import pytest
from planted_episodes import planted_episodes

from tasrp.algos.base import Algorithm, PolicyOutput
from tasrp.algos.lagrange import finished_episode_cost, lagrange_update
from tasrp.algos.macpo import constraint_value
from tasrp.algos.rollout import (
    EpisodeTally,
    build_batch,
    collect_rollout,
    init_normalizers,
    zero_tally,
)
from tasrp.config import TrainConfig
from tasrp.training.training_curves import EPISODE_METRICS, advance_window, init_window

BUDGET, BETA, LAMBDA_MAX, GAMMA = 0.25, 0.05, 10.0, 0.99


def planted_batch(costs):
    """Three finished episodes of team costs 1.0, 0.0, 0.5 by default, on [T, B] = [4, 6]."""
    return planted_episodes(4, 6, costs)


def test_episode_cost_is_the_mean_over_finished_episodes():
    episode_cost, episodes = finished_episode_cost(planted_batch((1.0, 0.0, 0.5)))
    assert float(episodes) == 3.0
    assert float(episode_cost) == pytest.approx(0.5)
    episode_cost, episodes = finished_episode_cost(planted_batch(()))
    assert float(episodes) == 0.0 and float(episode_cost) == 0.0


@pytest.mark.parametrize(
    ("costs", "start", "expected"),
    [
        ((1.0, 0.0, 0.5), 0.0, BETA * (0.5 - BUDGET)),
        ((1.0, 0.0, 0.5), 2.0, 2.0 + BETA * (0.5 - BUDGET)),
        ((0.0, 0.1), 0.5, 0.5 + BETA * (0.05 - BUDGET)),
        ((0.0,), 0.001, 0.0),  # projected onto 0
        ((0.0,), 0.0, 0.0),
        ((300.0,), 9.99, LAMBDA_MAX),  # projected onto the cap
        ((), 0.7, 0.7),  # no finished episode: no measurement, lambda_c stays
        ((), 0.0, 0.0),
    ],
)
def test_lagrange_step_on_planted_episodes(costs, start, expected):
    episode_cost, episodes = finished_episode_cost(planted_batch(costs))
    moved = lagrange_update(jnp.asarray(start), episode_cost, episodes, BUDGET, BETA, LAMBDA_MAX)
    assert float(moved) == pytest.approx(expected, abs=1e-7)


def test_macpo_constraint_value_from_the_same_episodes():
    # c = (1 - gamma) (EpCost - C), SafePO's rescaling of the per-episode constraint.
    c = constraint_value(planted_batch((1.0, 0.0, 0.5)), GAMMA, BUDGET)
    assert float(c) == pytest.approx((1.0 - GAMMA) * (0.5 - BUDGET), rel=1e-5)
    assert float(constraint_value(planted_batch((0.1,)), GAMMA, BUDGET)) < 0.0
    # No finished episode: c = 0 (on the boundary).
    assert float(constraint_value(planted_batch(()), GAMMA, BUDGET)) == 0.0


# A scripted batched environment: env b's episodes last LENGTHS[b] steps and every step costs
# agent a STEP_COST[b][a]; env 0 ends in failures, env 1 by its time limit, env 2 never within
# the rollout (its running cost must not count).
LENGTHS = (2, 3, 100)
STEP_COST = ((0.1, 0.3), (0.0, 0.2), (0.5, 0.5))
OBS, GLOBAL, AGENTS = 3, 2, 2


class ScriptedState(NamedTuple):
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict[str, Any]


class ScriptedEnv:
    envs = len(LENGTHS)

    def reset(self) -> ScriptedState:
        zeros = jnp.zeros((self.envs, AGENTS))
        info = self.info(jnp.zeros(self.envs, jnp.int32), zeros, jnp.zeros(self.envs, bool))
        return ScriptedState(jnp.zeros((self.envs, AGENTS, OBS)), zeros, jnp.zeros(self.envs), info)

    def info(self, step: jax.Array, acc_cost: jax.Array, done: jax.Array) -> dict[str, Any]:
        """The env info after a step to `step` with episode costs `acc_cost` [B, A]; done envs
        start their next episode."""
        failure = done & (jnp.arange(self.envs) == 0)
        false = jnp.zeros(self.envs, bool)
        return {
            "step": jnp.where(done, 0, step),
            "acc_cost": jnp.where(done[:, None], 0.0, acc_cost),
            "global_state": jnp.zeros((self.envs, GLOBAL)),
            "terminal_obs": jnp.zeros((self.envs, AGENTS, OBS)),
            "terminal_global_state": jnp.zeros((self.envs, GLOBAL)),
            "cost": jnp.asarray(STEP_COST),
            "failure": failure,
            "crash_obstacle": failure,
            "crash_boundary": false,
            "collision_uav": false,
            "episode_success": false,
            "episode_return": jnp.zeros((self.envs, AGENTS)),
            "episode_cost": acc_cost,
            "episode_length": step,
        }

    def step(self, state: ScriptedState, action: jax.Array) -> ScriptedState:
        del action
        step = state.info["step"] + 1
        acc_cost = state.info["acc_cost"] + jnp.asarray(STEP_COST)
        done = step >= jnp.asarray(LENGTHS)
        info = self.info(step, acc_cost, done)
        zeros = jnp.zeros((self.envs, AGENTS))
        return ScriptedState(state.obs, zeros, done.astype(jnp.float32), info)


def zero_policy(actor_params: Any, obs_norm: jax.Array, obs_raw: jax.Array) -> PolicyOutput:
    zeros = jnp.zeros((*obs_norm.shape[:-1], 4))
    return PolicyOutput(zeros, zeros, {})


def zero_values(critic_params: Any, critic_input: jax.Array) -> dict[str, jax.Array]:
    zeros = jnp.zeros(critic_input.shape[:-1])
    return {"reward": zeros, "cost": zeros}


SCRIPTED = Algorithm(
    name="scripted",
    uses_cost=True,
    init=None,
    policy=zero_policy,
    values=zero_values,
    update=None,
    metric_names=(),
)


def test_rollout_reports_the_episodes_that_finished_in_it():
    env = ScriptedEnv()
    stats = init_normalizers(OBS, GLOBAL)
    _, transitions, tally = collect_rollout(
        env, SCRIPTED, None, stats.obs, env.reset(), jax.random.PRNGKey(0), 6
    )
    # 6 steps: env 0 ends 3 episodes of team cost 2 x 0.2, env 1 two of 3 x 0.1; env 2's
    # running episode (cost 6 x 0.5 so far) is not counted.
    assert float(tally.episodes) == 5.0
    assert float(tally.cost_sum) == pytest.approx(3 * 0.4 + 2 * 0.3)
    batch, _ = build_batch(SCRIPTED, None, stats, transitions, TrainConfig())
    assert batch.episode_done.shape == batch.episode_cost.shape == (6, 3)
    episode_cost, episodes = finished_episode_cost(batch)
    assert float(episodes) == 5.0
    assert float(episode_cost) == pytest.approx((3 * 0.4 + 2 * 0.3) / 5)
    assert float(batch.episode_cost[:, 2].sum()) == 0.0
    # The curve window reports the same episodes under the names the reports read.
    _, point, _ = advance_window(
        init_window(()), tally, {}, jnp.asarray(0.3), jnp.asarray(0.5), steps_per_iteration=18,
        cadence=18,
    )
    assert float(point["episodes_finished"]) == 5.0
    assert float(point["episode_cost"]) == pytest.approx(float(episode_cost))
    assert float(point["lambda_c"]) == pytest.approx(0.3)
    assert "episode_cost" in EPISODE_METRICS


def test_curve_window_episode_cost_spans_its_iterations():
    def tally(episodes: float, cost_sum: float) -> EpisodeTally:
        return zero_tally()._replace(episodes=jnp.asarray(episodes), cost_sum=jnp.asarray(cost_sum))

    lagrange, std = jnp.asarray(0.0), jnp.asarray(0.5)
    window = init_window(())
    window, _, emit = advance_window(window, tally(2.0, 1.0), {}, lagrange, std, 10, 20)
    assert not bool(emit)
    _, point, emit = advance_window(window, tally(3.0, 0.5), {}, lagrange, std, 10, 20)
    assert bool(emit)
    assert float(point["episodes_finished"]) == 5.0
    assert float(point["episode_cost"]) == pytest.approx(1.5 / 5.0)
