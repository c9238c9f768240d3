"""The two-UAV pursuit environment: a Brax `PipelineEnv` on MuJoCo MJX.

MJX integrates the two quadrotors (Eq. 2 wrenches through site motors, contacts off,
dt 0.01 s, 2 physics steps per action, body rates bounded at `max_body_rate` after
each). The target, obstacles, crashes, captures, rewards and costs are plain JAX on the
state. `reset` and `step` are pure, jittable and
vmappable. The environment resets itself: on a done step (failure or the 1000-action
time limit) it draws a fresh layout and fresh starts from its own key, and keeps the
final observation and global state of the finished episode in `info` for bootstrapping
(Brax's stock AutoResetWrapper would replay the first state instead).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import PipelineEnv, State
from brax.mjx import pipeline as mjx_pipeline
from jax import Array

from tasrp.env import layout_index as ix
from tasrp.env.layouts import Layout, sample_layout
from tasrp.env.model import (
    NUM_UAVS,
    QPOS_PER_UAV,
    QVEL_PER_UAV,
    action_to_wrench,
    bound_body_rates,
    make_system,
)
from tasrp.env.observation import (
    PhysicalState,
    add_noise,
    encode_observation,
    global_state,
    observation_noise_std,
    observation_parts,
)
from tasrp.env.params import EnvParams
from tasrp.env.reward import (
    safety_cost,
    step_events,
    task_reward,
    team_progress,
    teammate_distance,
)
from tasrp.env.target import TargetState, init_target, step_target

_LEVEL = jnp.array([1.0, 0.0, 0.0, 0.0])


class PursuitEnv(PipelineEnv):
    """Cooperative two-UAV pursuit of a moving target among cylinders (paper section 3).

    `reset(key) -> State`, `step(state, action [2, 4]) -> State`; `state.obs` [2, 55],
    `state.reward` [2], `state.done` [] (1.0 when this step ended the episode).
    """

    def __init__(self, params: EnvParams | None = None):
        self.params = params or EnvParams()
        super().__init__(
            sys=make_system(self.params),
            backend="mjx",
            n_frames=self.params.physics_steps_per_action,
        )

    # -- sizes -----------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return ix.OBS_SIZE

    @property
    def action_size(self) -> int:
        return 4

    @property
    def num_agents(self) -> int:
        return NUM_UAVS

    @property
    def global_state_size(self) -> int:
        return ix.GLOBAL_STATE_SIZE

    # -- episode start -----------------------------------------------------------------
    def _initial_coordinates(self, layout: Layout) -> tuple[Array, Array]:
        qpos = jnp.concatenate(
            [jnp.concatenate([layout.uav_pos[i], _LEVEL]) for i in range(NUM_UAVS)]
        )
        return qpos, jnp.zeros(NUM_UAVS * QVEL_PER_UAV)

    def _new_episode(
        self, key: Array, scenario: Array | None = None
    ) -> tuple[Layout, TargetState, Array, Array]:
        k_layout, k_target = jax.random.split(key)
        layout = sample_layout(k_layout, self.params, scenario)
        target = init_target(
            k_target, layout.target_pos, layout.target_speed, layout.obstacles, self.params
        )
        qpos, qvel = self._initial_coordinates(layout)
        return layout, target, qpos, qvel

    @staticmethod
    def _zero_episode_stats() -> dict[str, Array]:
        return {
            "acc_return": jnp.zeros(NUM_UAVS),
            "acc_cost": jnp.zeros(NUM_UAVS),
            "acc_success": jnp.asarray(False),
            "acc_first_capture": jnp.asarray(-1, jnp.int32),
            "acc_captured_steps": jnp.asarray(0, jnp.int32),
            "acc_progress": jnp.zeros(()),
        }

    def reset(
        self, rng: Array, scenario: Array | None = None, noise_std: Array | None = None
    ) -> State:
        """A fresh episode; `scenario`, a traced index into SCENARIOS, overrides
        `params.scenario` (evaluation compiles one reset for all its scenarios); `noise_std`
        [4], traced, overrides the noise of `params.noise` (`observation_noise_std`) and is
        kept in `info["noise_std"]` for every later step and auto-reset."""
        if noise_std is None:
            noise_std = observation_noise_std(self.params)
        rng, k_episode, k_noise = jax.random.split(rng, 3)
        layout, target, qpos, qvel = self._new_episode(k_episode, scenario)
        pipeline_state = self.pipeline_init(qpos, qvel)
        phys = self._physical(qpos, qvel, target, layout.obstacles)
        obs = self._observe(k_noise, phys, noise_std)
        gstate = global_state(phys, self.params)
        false = jnp.asarray(False)
        info: dict[str, Any] = {
            "rng": rng,
            "noise_std": noise_std,
            "step": jnp.asarray(0, jnp.int32),
            **self._physical_info(phys, target),
            "layout_blocking": layout.blocking,
            "layout_gate": layout.gate,
            "global_state": gstate,
            "terminal_obs": obs,
            "terminal_global_state": gstate,
            "cost": jnp.zeros(NUM_UAVS),
            "crash_obstacle": false,
            "crash_boundary": false,
            "collision_uav": false,
            "captured": false,
            "failure": false,
            "truncated": false,
            **self._zero_episode_stats(),
            "episode_return": jnp.zeros(NUM_UAVS),
            "episode_cost": jnp.zeros(NUM_UAVS),
            "episode_success": false,
            "episode_length": jnp.asarray(0, jnp.int32),
            "episode_first_capture": jnp.asarray(-1, jnp.int32),
            "episode_captured_steps": jnp.asarray(0, jnp.int32),
        }
        return State(
            pipeline_state=pipeline_state,
            obs=obs,
            reward=jnp.zeros(NUM_UAVS),
            done=jnp.zeros(()),  # strong float32, as step returns: no retrace
            metrics={},
            info=info,
        )

    # -- helpers -----------------------------------------------------------------------
    @staticmethod
    def _physical(qpos: Array, qvel: Array, target: TargetState, obstacles: Array) -> PhysicalState:
        q = qpos.reshape(NUM_UAVS, QPOS_PER_UAV)
        v = qvel.reshape(NUM_UAVS, QVEL_PER_UAV)
        return PhysicalState(
            uav_pos=q[:, :3],
            uav_vel=v[:, :3],
            uav_quat=q[:, 3:7],
            uav_angvel=v[:, 3:6],
            target_pos=target.pos,
            target_vel=target.vel,
            obstacles=obstacles,
        )

    @staticmethod
    def _physical_info(phys: PhysicalState, target: TargetState) -> dict[str, Array]:
        return {
            "uav_pos": phys.uav_pos,
            "uav_vel": phys.uav_vel,
            "uav_quat": phys.uav_quat,
            "uav_angvel": phys.uav_angvel,
            "target_pos": target.pos,
            "target_vel": target.vel,
            "target_speed": target.speed,
            "target_waypoint": target.waypoint,
            "obstacles": phys.obstacles,
        }

    def _observe(self, key: Array, phys: PhysicalState, noise_std: Array | None = None) -> Array:
        """The observation [2, 55] with noise of std `noise_std` (default: params.noise's)."""
        if noise_std is None:
            noise_std = observation_noise_std(self.params)
        parts = add_noise(key, observation_parts(phys, self.params), self.params, noise_std)
        return encode_observation(parts, self.params)

    # -- transition --------------------------------------------------------------------
    def pipeline_step(self, pipeline_state: Any, action: Array) -> Any:
        """Brax's `physics_steps_per_action` MJX steps, each followed by the body-rate
        bound `max_body_rate`: without it a saturating torque policy drives the explicitly
        integrated gyroscopic terms to non-finite rates (docs/environment.md "Physics")."""

        def physics_step(state: Any, _: None) -> tuple[Any, None]:
            state = mjx_pipeline.step(self.sys, state, action)
            qvel = bound_body_rates(state.qvel, self.params.max_body_rate)
            return state.replace(qvel=qvel, qd=qvel), None

        steps = self.params.physics_steps_per_action
        return jax.lax.scan(physics_step, pipeline_state, None, length=steps)[0]

    def step(self, state: State, action: Array) -> State:
        """One action period, auto-resetting on done steps (pure, vmappable)."""
        stepped, reset_key = self.transition(state, action)
        payload = self.reset_payload(reset_key, state.info["noise_std"])
        return apply_reset(stepped, payload, stepped.done > 0)

    def transition(self, state: State, action: Array) -> tuple[State, Array]:
        """The step without the reset: -> (state after the step, key for a fresh episode).

        On a done step the returned state is the finished episode's final state; callers
        must apply `reset_payload` (see `step` and `BatchedPursuitEnv`).
        """
        p, info = self.params, state.info
        rng, k_target, k_noise, reset_key = jax.random.split(info["rng"], 4)
        action = jnp.clip(action, -1.0, 1.0)
        pipeline_state = self.pipeline_step(
            state.pipeline_state, action_to_wrench(action, p).reshape(-1)
        )
        obstacles = info["obstacles"]
        target_before = TargetState(
            info["target_pos"], info["target_vel"], info["target_speed"], info["target_waypoint"]
        )
        q = pipeline_state.qpos.reshape(NUM_UAVS, QPOS_PER_UAV)
        target = step_target(k_target, target_before, obstacles, q[:, :3], p)
        phys = self._physical(pipeline_state.qpos, pipeline_state.qvel, target, obstacles)

        events = step_events(phys.uav_pos, target.pos, obstacles, p)
        failure = events.failure
        t = info["step"] + 1
        truncated = (t >= p.episode_actions) & ~failure
        done = failure | truncated
        dist_before = jnp.linalg.norm(info["target_pos"][None] - info["uav_pos"], axis=-1)
        dist_after = jnp.linalg.norm(target.pos[None] - phys.uav_pos, axis=-1)
        reward = task_reward(
            dist_before,
            dist_after,
            teammate_distance(phys.uav_pos),
            failure,
            phys.uav_angvel,
            action[:, 0],
            p,
            info["acc_progress"],
        )
        cost = safety_cost(phys.uav_pos, obstacles, failure, p)
        obs = self._observe(k_noise, phys, info["noise_std"])
        gstate = global_state(phys, p)
        first = jnp.where(
            (info["acc_first_capture"] < 0) & events.captured, t, info["acc_first_capture"]
        )
        running = {
            "acc_return": info["acc_return"] + reward,
            "acc_cost": info["acc_cost"] + cost,
            "acc_success": info["acc_success"] | events.captured,
            "acc_first_capture": first,
            "acc_captured_steps": info["acc_captured_steps"] + events.captured.astype(jnp.int32),
            "acc_progress": info["acc_progress"] + team_progress(dist_before, dist_after, p),
        }
        new_info = {
            **info,
            **running,
            "rng": rng,
            "step": t,
            **self._physical_info(phys, target),
            "global_state": gstate,
            "terminal_obs": obs,
            "terminal_global_state": gstate,
            "cost": cost,
            "crash_obstacle": events.crash_obstacle,
            "crash_boundary": events.crash_boundary,
            "collision_uav": events.collision_uav,
            "captured": events.captured,
            "failure": failure,
            "truncated": truncated,
            "episode_return": running["acc_return"],
            "episode_cost": running["acc_cost"],
            "episode_success": running["acc_success"],
            "episode_length": t,
            "episode_first_capture": first,
            "episode_captured_steps": running["acc_captured_steps"],
        }
        stepped = state.replace(
            pipeline_state=pipeline_state,
            obs=obs,
            reward=reward,
            done=done.astype(jnp.float32),
            info=new_info,
        )
        return stepped, reset_key

    def reset_payload(self, key: Array, noise_std: Array) -> dict[str, Array]:
        """What a fresh episode writes into a state: coordinates, layout, info, obs (with
        noise of std `noise_std` [4], the env state's `info["noise_std"]`)."""
        k_episode, k_noise = jax.random.split(key)
        layout, target, qpos, qvel = self._new_episode(k_episode)
        phys = self._physical(qpos, qvel, target, layout.obstacles)
        info = {
            **self._physical_info(phys, target),
            **self._zero_episode_stats(),
            "step": jnp.asarray(0, jnp.int32),
            "layout_blocking": layout.blocking,
            "layout_gate": layout.gate,
            "global_state": global_state(phys, self.params),
        }
        obs = self._observe(k_noise, phys, noise_std)
        return {"qpos": qpos, "qvel": qvel, "obs": obs, "info": info}


def apply_reset(state: State, payload: dict[str, Array], mask: Array) -> State:
    """Replace `state` by the fresh episode in `payload` where `mask` is true.

    Works for one env (mask []) and, with matching leading dims, for a batch. Only qpos and
    qvel are written into the MJX data: the next mjx.step recomputes everything else.
    """

    def pick(fresh: Array, current: Array) -> Array:
        m = mask.reshape(mask.shape + (1,) * (current.ndim - mask.ndim))
        return jnp.where(m, fresh, current)

    qpos = pick(payload["qpos"], state.pipeline_state.qpos)
    qvel = pick(payload["qvel"], state.pipeline_state.qvel)
    info = dict(state.info)
    for key, fresh in payload["info"].items():
        info[key] = pick(fresh, info[key])
    return state.replace(
        pipeline_state=state.pipeline_state.replace(qpos=qpos, qvel=qvel, q=qpos, qd=qvel),
        obs=pick(payload["obs"], state.obs),
        info=info,
    )


# The fields of the MJX data that carry over from one step to the next: MuJoCo's
# integration state (mjtState's mjSTATE_INTEGRATION, plus MJX's `plastic`) and
# qfrc_constraint, which the next step reads too (with contacts off no constraint is solved
# and MJX keeps the field as it was; found by poisoning each field, tests/test_train_loop.py).
# The next step's forward pass recomputes every other field before anything reads it.
CARRIED_PHYSICS = frozenset(
    {
        "time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "plastic",
        "ctrl", "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat",
        "userdata", "qfrc_constraint",
    }
)  # fmt: skip


def forget_recomputed_physics(state: State) -> State:
    """`state` (one env or a batch) with every MJX data field outside CARRIED_PHYSICS
    zeroed: stepping it gives the same states, observations and rewards as stepping
    `state`, bit for bit, and as a checkpoint it compresses better (docs/BENCHMARKS.md
    "Measurements cited by code comments").
    """

    def keep_or_zero(path: tuple[Any, ...], leaf: Array) -> Array:
        return leaf if path[0].name in CARRIED_PHYSICS else jnp.zeros_like(leaf)

    physics = jax.tree_util.tree_map_with_path(keep_or_zero, state.pipeline_state)
    return state.replace(pipeline_state=physics)
