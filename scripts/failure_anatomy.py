"""How and when a stored policy's evaluation episodes fail: a CPU diagnostic (issue 30).

Re-runs a finished run's stored policy (its `policy` artifact, as `tasrp evaluate` does) on
the validation protocol and records every step of every episode, then describes the
failures the evaluation table only counts: when in the episode each kind happens, where the
two UAVs were relative to the target and to each other in the second before an inter-UAV
collision, how much of an episode both UAVs spend inside the capture radius or within
d_min of each other, and, for the obstacle crashes after the first 2 s, whether the UAV that
hit was on the target (inside the capture radius in its last second) and how close the
target itself was to an obstacle.

    JAX_PLATFORMS=cpu python scripts/failure_anatomy.py --db registry/calibration.db \
        --runs 6 7 10 --instances 128 --out /tmp/anatomy.json

Prints one block per run and scenario; `--out` writes the same numbers as JSON. Nothing is
written to the database.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tasrp.config import VALIDATION_PROTOCOL, VALIDATION_SCENARIOS, RunConfig
from tasrp.env import PursuitEnv
from tasrp.platform.reevaluate import ReevaluationError, evaluation_protocol, find_policy
from tasrp.store.database import open_database
from tasrp.training.evaluate import ScenarioEvaluator
from tasrp.training.train import load_policy_file, make_policy_apply

LOOKBACK_S = 1.0  # the window before a collision or late crash that is described


def record_episodes(
    config: RunConfig,
    policy: Any,
    scenario: str,
    apply: Callable[[Any, jax.Array], jax.Array] | None = None,
) -> dict[str, np.ndarray]:
    """Every step of `config.eval`'s episodes of one scenario, without auto-reset:
    uav `[T, B, 2, 3]`, target `[T, B, 3]` (after each action) and the step's flags
    `[T, B]` (done, crash_obstacle, crash_boundary, collision_uav), T = episode_actions;
    the starts and the layout's obstacles `start_obstacles [B, M, 5]` (x, y, radius,
    height, active).

    `apply(policy, obs [B, 2, O]) -> actions [B, 2, 4]` defaults to the run's trained
    policy (`make_policy_apply`); a scripted controller passes its own."""
    apply = make_policy_apply(config) if apply is None else apply
    initial = ScenarioEvaluator(config, apply).initial_states(scenario)
    env = PursuitEnv(config.env.replace(scenario="mixed"))
    transition = jax.vmap(env.transition)

    def step(state: Any, _: None) -> tuple[Any, dict[str, jax.Array]]:
        state, _ = transition(state, apply(policy, state.obs))
        info = state.info
        return state, {
            "uav": info["uav_pos"], "target": info["target_pos"], "done": state.done > 0,
            "crash_obstacle": info["crash_obstacle"], "crash_boundary": info["crash_boundary"],
            "collision_uav": info["collision_uav"],
        }

    start = {"uav": initial.info["uav_pos"], "target": initial.info["target_pos"],
             "obstacles": initial.info["obstacles"]}
    run = jax.jit(lambda s: jax.lax.scan(step, s, None, length=config.env.episode_actions)[1])
    steps = jax.device_get(run(initial))
    return {k: np.asarray(v) for k, v in steps.items()} | {
        f"start_{k}": np.asarray(v) for k, v in start.items()
    }


def describe(steps: dict[str, np.ndarray], config: RunConfig) -> dict[str, Any]:
    """The numbers of one scenario's episodes (the module docstring's list)."""
    env = config.env
    dt = float(env.action_dt)
    horizon, batch = steps["done"].shape
    ended = steps["done"].any(axis=0)
    end = np.where(ended, steps["done"].argmax(axis=0), horizon - 1)  # [B]
    live = np.arange(horizon)[:, None] <= end[None, :]  # [T, B] steps up to the end
    distance = np.linalg.norm(steps["uav"] - steps["target"][:, :, None, :], axis=-1)  # [T,B,2]
    separation = np.linalg.norm(steps["uav"][:, :, 0] - steps["uav"][:, :, 1], axis=-1)
    at_end = {k: steps[k][end, np.arange(batch)] & ended for k in
              ("collision_uav", "crash_obstacle", "crash_boundary")}
    capture = float(env.capture_radius)
    inside = distance <= capture
    close = separation < env.teammate_safe_distance
    out: dict[str, Any] = {
        "episodes": int(batch),
        "start_separation_m": _quantiles(
            np.linalg.norm(steps["start_uav"][:, 0] - steps["start_uav"][:, 1], axis=-1)
        ),
        "share_of_live_steps_both_inside_capture": float((inside.all(-1) & live).sum()
                                                          / live.sum()),
        "share_of_live_steps_one_inside_capture": float((inside.any(-1) & live).sum()
                                                         / live.sum()),
        "share_of_live_steps_within_d_min": float((close & live).sum() / live.sum()),
    }
    # Speed at the end: the faster UAV's displacement over the last action (m/s).
    previous = np.where((end > 0)[:, None, None], steps["uav"][np.maximum(end - 1, 0),
                                                             np.arange(batch)],
                        steps["start_uav"])
    speed = np.linalg.norm(steps["uav"][end, np.arange(batch)] - previous, axis=-1).max(-1) / dt
    for kind, flags in at_end.items():
        times = (end[flags] + 1) * dt
        out[kind] = {"episodes": int(flags.sum()), "time_s": _quantiles(times),
                     "share_of_episodes_before_2s": float((flags & ((end + 1) * dt <= 2.0)).mean()),
                     "speed_at_end_m_s": _quantiles(speed[flags])}
    collided = np.flatnonzero(at_end["collision_uav"])
    if collided.size:
        first, in_window = _lookback(end[collided], horizon, dt)  # [C], [T, C]
        at_collision = distance[end[collided], collided]  # [C, 2]
        out["collision_context"] = {
            "nearer_uav_to_target_m": _quantiles(at_collision.min(-1)),
            "farther_uav_to_target_m": _quantiles(at_collision.max(-1)),
            "share_both_inside_capture_at_collision": float(
                (at_collision <= capture).all(-1).mean()),
            "share_either_inside_capture_in_last_second": float(
                ((inside[:, collided].any(-1)) & in_window).any(0).mean()),
            "separation_1s_before_m": _quantiles(separation[first, collided]),
            "steps_within_d_min_before": _quantiles((close[:, collided] & in_window).sum(0)),
        }
    late = np.flatnonzero(at_end["crash_obstacle"] & ((end + 1) * dt > 2.0))
    if late.size:
        out["late_obstacle_crash_context"] = _late_crash_context(
            steps, late, end[late], distance, live, capture, dt
        )
    return out


def _lookback(end: np.ndarray, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The LOOKBACK_S window before each episode's last step `end [E]`: its first step
    `[E]` and the mask `[T, E]` of the steps from there to `end`."""
    first = np.maximum(0, end - max(1, round(LOOKBACK_S / dt)))
    t = np.arange(horizon)[:, None]
    return first, (t >= first) & (t <= end)


def _surface_distance(points: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Horizontal distance from `points [..., E, K, 3]` to the nearest active cylinder's
    surface, `obstacles [E, M, 5]` of each episode E; returns `[..., E, K]`."""
    gap = np.linalg.norm(points[..., None, :2] - obstacles[:, None, :, :2], axis=-1)
    gap = gap - obstacles[:, None, :, 2]
    return np.where(obstacles[:, None, :, 4] > 0, gap, np.inf).min(-1)


def _late_crash_context(
    steps: dict[str, np.ndarray], episodes: np.ndarray, end: np.ndarray,
    distance: np.ndarray, live: np.ndarray, capture: float, dt: float,
) -> dict[str, Any]:
    """The obstacle crashes after 2 s (`episodes`, ending at steps `end`): which UAV hit
    (the nearer to a cylinder), whether it was inside the capture radius in its last
    second, and the target's clearance from the cylinders at the crash and over the
    episodes' live steps."""
    obstacles = steps["start_obstacles"][episodes]  # [E, M, 5]
    uav = steps["uav"][end, episodes]  # [E, 2, 3]
    hitter = _surface_distance(uav, obstacles).argmin(-1)  # [E]
    _, in_window = _lookback(end, distance.shape[0], dt)  # [T, E]
    hitter_inside = distance[:, episodes, hitter] <= capture  # [T, E]
    target = steps["target"][:, episodes]  # [T, E, 3]
    target_clearance = _surface_distance(target[:, :, None, :], obstacles)[..., 0]  # [T, E]
    at_crash = target_clearance[end, np.arange(episodes.size)]
    return {
        "episodes": int(episodes.size),
        "hitting_uav_to_target_m": _quantiles(distance[end, episodes, hitter]),
        "share_hitting_uav_inside_capture_in_last_second": float(
            (hitter_inside & in_window).any(0).mean()),
        "target_clearance_at_crash_m": _quantiles(at_crash),
        "share_target_within_capture_radius_of_a_cylinder_at_crash": float(
            (at_crash <= capture).mean()),
        "share_of_their_live_steps_target_within_capture_radius_of_a_cylinder": float(
            ((target_clearance <= capture) & live[:, episodes]).sum()
            / live[:, episodes].sum()),
    }


def _quantiles(values: Any) -> dict[str, float] | None:
    """10th, 50th and 90th percentiles (None for no values)."""
    values = np.asarray(values, np.float64)
    if values.size == 0:
        return None
    p10, p50, p90 = np.percentile(values, [10, 50, 90])
    return {"p10": round(float(p10), 3), "p50": round(float(p50), 3),
            "p90": round(float(p90), 3)}


def probe_parser(description: str, runs_help: str, instances: int) -> argparse.ArgumentParser:
    """The arguments of the CPU probes that re-run stored policies (this script,
    gate_probe.py): --db, --runs, --instances (default `instances`), --scenarios, --out."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--db", required=True, help="database URL or SQLite path")
    parser.add_argument("--runs", nargs="+", required=True, help=runs_help)
    parser.add_argument("--instances", type=int, default=instances, help="episodes per scenario")
    parser.add_argument("--scenarios", nargs="+", default=list(VALIDATION_SCENARIOS))
    parser.add_argument("--out", type=Path, help="write the numbers as JSON here")
    return parser


def stored_policy(
    database: Any, ref: str, instances: int, scenarios: list[str]
) -> tuple[int, RunConfig, Any]:
    """(run id, config, policy) of a done run with a stored policy: its config with the
    validation protocol of one round of `instances` episodes on `scenarios`, and its policy
    file loaded. Raises ReevaluationError (one line) for a run that has none."""
    found = find_policy(database, ref, Path.cwd())
    protocol = evaluation_protocol(found.config, rounds=1, instances=instances,
                                   scenarios=tuple(scenarios), protocol=VALIDATION_PROTOCOL)
    config = dataclasses.replace(found.config, eval=protocol)
    return found.run_id, config, load_policy_file(found.policy_path, config)


def main(argv: list[str] | None = None) -> int:
    parser = probe_parser(__doc__.split("\n\n")[0], "run ids (done, with a policy)", 128)
    args = parser.parse_args(argv)
    database = open_database(args.db, upgrade=False, must_exist=True)
    results: dict[str, Any] = {}
    for ref in args.runs:
        try:
            run_id, config, policy = stored_policy(database, ref, args.instances, args.scenarios)
        except ReevaluationError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        for scenario in args.scenarios:
            numbers = describe(record_episodes(config, policy, scenario), config)
            key = f"run {run_id} {config.algorithm} {scenario}"
            results[key] = numbers
            print(key, json.dumps(numbers, indent=1), flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
