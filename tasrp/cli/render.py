"""Look at the environment: a layout from above and a short 3-D rollout.

The drawing itself is the report's Figure 7 / Figure 8 code (`tasrp.report.figures`);
this module only produces the arrays from the environment.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from tasrp.env import make_env
from tasrp.env.pursuit import PursuitEnv
from tasrp.report.figures import (
    LayoutView,
    TrajectoryView,
    build_figure7,
    build_figure8,
    write_figure,
)

Policy = Callable[[Array], Array]  # obs [2, 55] -> action [2, 4]


def hover_policy(env: PursuitEnv) -> Policy:
    """Both UAVs command hover thrust and zero torques (the UAVs stay, the target moves)."""
    action = jnp.array([env.params.hover_command, 0.0, 0.0, 0.0])
    return lambda obs: jnp.broadcast_to(action, (obs.shape[0], 4))


def rollout(env: PursuitEnv, key: Array, policy: Policy, steps: int) -> dict[str, np.ndarray]:
    """Run one episode for up to `steps` actions (stops at the first done).

    -> uav [T, 2, 3], target [T, 3] positions, obstacles [M, 5], and the done step.
    """

    def body(state, _):
        nxt, _ = env.transition(state, policy(state.obs))
        return nxt, (nxt.info["uav_pos"], nxt.info["target_pos"], nxt.done)

    state = env.reset(key)
    _, (uav, target, done) = jax.jit(lambda s: jax.lax.scan(body, s, None, steps))(state)
    done = np.asarray(done)
    end = int(np.argmax(done)) + 1 if done.any() else steps
    return {
        "uav": np.concatenate([np.asarray(state.info["uav_pos"])[None], np.asarray(uav)[:end]]),
        "target": np.concatenate(
            [np.asarray(state.info["target_pos"])[None], np.asarray(target)[:end]]
        ),
        "obstacles": np.asarray(state.info["obstacles"]),
    }


def show(scenario: str, seed: int, out_dir: Path, steps: int = 250) -> dict[str, Path]:
    """Write `<scenario>-seed<seed>-layout.png/.pdf` and `-rollout.png/.pdf` into `out_dir`."""
    env = make_env(scenario=scenario)
    key = jax.random.PRNGKey(seed)
    path = rollout(env, key, hover_policy(env), steps)
    label = f"{scenario} (seed {seed})"
    layout = LayoutView(
        scenario=label,
        obstacles=path["obstacles"],
        arena_radius=env.params.arena_radius,
        uav_starts=path["uav"][0],
        target_start=path["target"][0],
    )
    trajectory = TrajectoryView(
        scenario=f"{label}, hover commands",
        obstacles=path["obstacles"],
        arena_radius=env.params.arena_radius,
        arena_height=env.params.z_max,
        uav_trajectories=np.swapaxes(path["uav"], 0, 1),
        target_trajectory=path["target"],
    )
    stem = f"{scenario}-seed{seed}"
    written = {}
    figures = (("layout", build_figure7([layout])), ("rollout", build_figure8([trajectory])))
    for kind, fig in figures:
        for suffix, p in write_figure(fig, out_dir, f"{stem}-{kind}").items():
            written[f"{kind}.{suffix}"] = p
    return written
