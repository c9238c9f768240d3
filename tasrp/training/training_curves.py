"""Training curves at a fixed cadence in environment steps, accumulated inside the jitted loop.

The window lives in the training state (so a resumed run emits exactly the points of an
uninterrupted one): each iteration adds its episode tally and its update metrics; when the
iteration's last environment step crosses a multiple of `cadence`, the iteration emits one
point (its `emit` flag is set) and the window restarts. Episode metrics cover the episodes that
ended inside the window; learner metrics are means over the window's iterations (`entropy`
among them, for every algorithm); lambda_c and policy_std (the mean over agents and action
dimensions of the policy's std, `networks.policy_std`) are their values at the window's end.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tasrp.algos.rollout import EpisodeTally, zero_tally

Array = jax.Array

# Emitted only when the window saw at least one finished episode.
EPISODE_METRICS = (
    "success_rate",
    "obstacle_crash_rate",
    "boundary_crash_rate",
    "collision_rate",
    "collisions",
    "mean_return",
    "episode_cost",
    "mean_length",
)


@struct.dataclass
class CurveWindow:
    """Sums since the last emitted point; steps_into_window < cadence (int32, no overflow)."""

    tally: EpisodeTally
    learner_sums: dict[str, Array]
    iterations: Array
    steps_into_window: Array


def init_window(metric_names: tuple[str, ...]) -> CurveWindow:
    return CurveWindow(
        tally=zero_tally(),
        learner_sums={name: jnp.zeros((), jnp.float32) for name in metric_names},
        iterations=jnp.zeros((), jnp.float32),
        steps_into_window=jnp.zeros((), jnp.int32),
    )


def window_point(window: CurveWindow, lagrange: Array, policy_std: Array) -> dict[str, Array]:
    """The curve point of a window (episode rates are 0 when no episode ended: see
    `episodes_finished`). episode_cost is the mean team cost (EpCost) of its finished episodes."""
    tally = window.tally
    per_episode = 1.0 / jnp.maximum(tally.episodes, 1.0)
    point = {
        "episodes_finished": tally.episodes,
        "success_rate": tally.success * per_episode,
        "obstacle_crash_rate": tally.crash_obstacle * per_episode,
        "boundary_crash_rate": tally.crash_boundary * per_episode,
        "collision_rate": tally.collision_uav * per_episode,
        "collisions": tally.collision_uav,
        "mean_return": tally.return_sum * per_episode,
        "episode_cost": tally.cost_sum * per_episode,
        "mean_length": tally.length_sum * per_episode,
        "lambda_c": lagrange,
        "policy_std": policy_std,
    }
    per_iteration = 1.0 / jnp.maximum(window.iterations, 1.0)
    point.update({name: total * per_iteration for name, total in window.learner_sums.items()})
    return point


def advance_window(
    window: CurveWindow,
    tally: EpisodeTally,
    learner_metrics: dict[str, Array],
    lagrange: Array,
    policy_std: Array,
    steps_per_iteration: int,
    cadence: int,
) -> tuple[CurveWindow, dict[str, Array], Array]:
    """Add one iteration; returns (next window, the point, emit flag)."""
    added = CurveWindow(
        tally=EpisodeTally(*(a + b for a, b in zip(window.tally, tally, strict=True))),
        learner_sums={
            name: window.learner_sums[name] + learner_metrics[name].astype(jnp.float32)
            for name in window.learner_sums
        },
        iterations=window.iterations + 1.0,
        steps_into_window=window.steps_into_window + steps_per_iteration,
    )
    emit = added.steps_into_window >= cadence
    point = window_point(added, lagrange, policy_std)
    fresh = init_window(tuple(window.learner_sums))
    fresh = fresh.replace(steps_into_window=added.steps_into_window % cadence)
    next_window = jax.tree_util.tree_map(lambda f, a: jnp.where(emit, f, a), fresh, added)
    return next_window, point, emit


def curve_rows(metrics: dict[str, Any], steps_per_iteration: int) -> list[tuple[int, str, float]]:
    """(env_step, metric, value) rows of one seed's chunk metrics (arrays `[n_iterations]`).

    env_step is the step count at the end of the emitting iteration; episode metrics appear
    only for windows in which an episode ended.
    """
    emit = np.asarray(metrics["curve_emit"])
    iterations = np.asarray(metrics["iteration"])
    curve = {name: np.asarray(values) for name, values in metrics["curve"].items()}
    rows = []
    for i in np.flatnonzero(emit):
        env_step = (int(iterations[i]) + 1) * steps_per_iteration
        has_episodes = curve["episodes_finished"][i] > 0
        for name, values in curve.items():
            if name in EPISODE_METRICS and not has_episodes:
                continue
            rows.append((env_step, name, float(values[i])))
    return rows
