"""Per-episode statistics of the evaluation (SPEC §6) and the metrics of a round.

`StepOutcome` is what one step did to an episode, `EpisodeStats` what the episode did so
far (`accumulate` folds a step in, frozen after the episode's end); `round_metrics` turns
a round's episodes into the fields of an `EvaluationRow`. Pure: jax in, numpy out of
`round_metrics`; the programs that produce the steps are `tasrp.training.evaluate`'s.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class StepOutcome(NamedTuple):
    """What one environment step did to one episode (leaves `[]`, or `[T]` for a sequence).

    done: the step ended the episode (failure or time limit); captured: a UAV within r_c
    after the step (Eq. 10); crash_* / collision_uav: the termination flags of the step;
    reward / cost: the step's reward and cost averaged over the two agents.
    """

    done: Array
    captured: Array
    crash_obstacle: Array
    crash_boundary: Array
    collision_uav: Array
    reward: Array
    cost: Array


class EpisodeStats(NamedTuple):
    """Running statistics of an episode up to and including its first done step.

    length counts actions taken (<= episode_actions); first_capture is the number of actions
    after which the first capture was seen (-1: none); captured_steps counts the steps that
    ended with a capture; the three termination flags are those of the final step; return_
    and cost are the sums of the per-agent-mean reward and cost.
    """

    finished: Array
    length: Array
    captured_any: Array
    first_capture: Array
    captured_steps: Array
    crash_obstacle: Array
    crash_boundary: Array
    collision_uav: Array
    return_: Array
    cost: Array


def initial_stats(shape: tuple[int, ...] = ()) -> EpisodeStats:
    """Statistics of episodes that have not taken a step yet, leaves `shape`."""
    false = jnp.zeros(shape, bool)
    zero = jnp.zeros(shape, jnp.int32)
    return EpisodeStats(
        finished=false,
        length=zero,
        captured_any=false,
        first_capture=jnp.full(shape, -1, jnp.int32),
        captured_steps=zero,
        crash_obstacle=false,
        crash_boundary=false,
        collision_uav=false,
        return_=jnp.zeros(shape, jnp.float32),
        cost=jnp.zeros(shape, jnp.float32),
    )


def accumulate(stats: EpisodeStats, step: StepOutcome) -> EpisodeStats:
    """Add one step to episodes that are still running; finished ones are left unchanged.

    `jnp.where` (not a multiply by the mask) keeps whatever a finished env computes after
    its end, NaN included, out of the statistics.
    """
    live = ~stats.finished
    length = jnp.where(live, stats.length + 1, stats.length)
    captured_now = live & step.captured
    first = jnp.where(captured_now & (stats.first_capture < 0), length, stats.first_capture)
    ends = live & step.done
    return EpisodeStats(
        finished=stats.finished | ends,
        length=length,
        captured_any=stats.captured_any | captured_now,
        first_capture=first,
        captured_steps=stats.captured_steps + captured_now.astype(jnp.int32),
        crash_obstacle=jnp.where(ends, step.crash_obstacle, stats.crash_obstacle),
        crash_boundary=jnp.where(ends, step.crash_boundary, stats.crash_boundary),
        collision_uav=jnp.where(ends, step.collision_uav, stats.collision_uav),
        return_=jnp.where(live, stats.return_ + step.reward, stats.return_),
        cost=jnp.where(live, stats.cost + step.cost, stats.cost),
    )


def episode_stats(steps: StepOutcome) -> EpisodeStats:
    """Fold a step sequence (leaves `[T]`) into one episode's statistics.

    Steps after the first done are ignored; the rollout applies the same `accumulate` to a
    batch of envs step by step.
    """
    final, _ = jax.lax.scan(
        lambda stats, step: (accumulate(stats, step), None), initial_stats(), steps
    )
    return final


def step_outcome(state: Any) -> StepOutcome:
    """The StepOutcome of a Brax state returned by `PursuitEnv.transition` (any batch dims)."""
    info = state.info
    return StepOutcome(
        done=state.done > 0,
        captured=info["captured"],
        crash_obstacle=info["crash_obstacle"],
        crash_boundary=info["crash_boundary"],
        collision_uav=info["collision_uav"],
        reward=jnp.mean(state.reward, axis=-1),
        cost=jnp.mean(info["cost"], axis=-1),
    )


def round_metrics(stats: EpisodeStats, action_dt: float) -> dict[str, Any]:
    """The metrics of one round from its episodes' statistics (leaves `[N]`, numpy or jax).

    Rates are shares of the N episodes; a capture followed by a crash counts as a success
    and as a crash; a time-limit truncation is no crash. inter_uav_collisions counts the
    episodes that ended in a collision. time_to_first_capture (s) averages over the
    episodes that captured (NaN when none did); captured_share is the mean over episodes of
    captured steps / episode steps; mean_return / mean_cost are means over episodes of the
    per-agent-mean sums. Keys are EvaluationRow's fields (less scenario and round).
    """
    length = np.asarray(stats.length, np.float64)
    captured_any = np.asarray(stats.captured_any, bool)
    crash_obstacle = np.asarray(stats.crash_obstacle, bool)
    crash_boundary = np.asarray(stats.crash_boundary, bool)
    collision = np.asarray(stats.collision_uav, bool)
    failure = crash_obstacle | crash_boundary | collision
    first = np.asarray(stats.first_capture, np.float64)
    time_to_capture = (
        float(np.mean(first[captured_any]) * action_dt) if captured_any.any() else math.nan
    )
    return {
        "instances": int(length.shape[0]),
        "success_rate": float(np.mean(captured_any)),
        "obstacle_crash_rate": float(np.mean(crash_obstacle)),
        "boundary_crash_rate": float(np.mean(crash_boundary)),
        "inter_uav_collisions": int(np.sum(collision)),
        "time_to_first_capture": time_to_capture,
        "captured_share": float(np.mean(np.asarray(stats.captured_steps) / length)),
        "mean_return": float(np.mean(np.asarray(stats.return_, np.float64))),
        "mean_cost": float(np.mean(np.asarray(stats.cost, np.float64))),
        "extras": {
            "failure_rate": float(np.mean(failure)),
            "truncation_rate": float(np.mean(~failure)),
            "mean_length_s": float(np.mean(length) * action_dt),
        },
    }
