"""The quadrotor pursuit environment (paper section 3, SPEC §3).

Public API::

    env = make_env(scenario="mixed", noise="clean", episode_actions=1000)
    state = env.reset(key)                  # state.obs [2, 55]
    state = env.step(state, action)         # action [2, 4] in [-1, 1]

`state.info` carries the world-frame physical state (`uav_pos` [2, 3], `uav_vel` [2, 3],
`uav_quat` [2, 4] (w, x, y, z), `uav_angvel` [2, 3] body, `target_pos` [3],
`target_vel` [3], `obstacles` [5, 5] as (x, y, radius, height, active)), the critics'
`global_state` [57], per-agent `cost` [2], the per-step booleans `crash_obstacle`,
`crash_boundary`, `collision_uav`, `captured`, `failure`, `truncated`, and on done steps
the finished episode's `terminal_obs`, `terminal_global_state` and `episode_*` statistics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tasrp.env.params import NOISE_MODES, SCENARIOS, EnvParams

if TYPE_CHECKING:
    from tasrp.env.pursuit import PursuitEnv

__all__ = ["EnvParams", "PursuitEnv", "make_env", "SCENARIOS", "NOISE_MODES"]

# jax, brax and mujoco load only when the environment itself is needed, so that
# validating a grid or `tasrp --help` stays fast.
_LAZY = {"PursuitEnv": "tasrp.env.pursuit"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'tasrp.env' has no attribute {name!r}")


def make_env(scenario: str = "mixed", noise: str = "clean", **overrides: Any) -> PursuitEnv:
    """Build the pursuit env for a layout distribution and observation mode.

    `overrides` are EnvParams fields (e.g. `episode_actions=200`,
    `min_active_obstacles=0, max_active_obstacles=0` for an obstacle-free arena).
    """
    from tasrp.env.pursuit import PursuitEnv

    unknown = sorted(set(overrides) - set(EnvParams.field_names()))
    if unknown:
        raise ValueError(f"unknown environment parameter(s) {unknown}")
    return PursuitEnv(EnvParams(scenario=scenario, noise=noise, **overrides))
