"""Does TASRP's teacher make a scripted pursuer crash less? A CPU diagnostic (issue 30).

A scripted pursuer flies at the target: a velocity command of `--speed` m/s towards it, an
acceleration towards that command, and an attitude PD on the torque commands that tilts the
thrust along it (the controller of docs/environment.md "Where the gate stands"). Three
variants fly the same validation episodes:

* `plain`: the controller alone (it also keeps off its teammate, so that collisions between
  the two pursuers do not end the episodes before an obstacle can);
* `residual`: the controller plus M(r delta_tea) on its roll and pitch commands (Eqs. 22,
  24-28 with the gate open, alpha = alpha_max r): the action a TASRP actor produces when its
  safety head matches the teacher exactly and its gate head outputs 1;
* `direction`: the teacher's lateral direction, scaled by r, added to the commanded
  acceleration instead (`--accel` m/s^2 at the teacher's full magnitude): not the paper's
  design, a check of the teacher's geometry apart from where the residual acts.

    JAX_PLATFORMS=cpu python scripts/teacher_probe.py --instances 256 --speed 1.5 \
        --out /tmp/teacher.json    # docs/training.md's table

Prints one line per variant and scenario (`failure_anatomy.describe`'s numbers, in short);
`--out` writes them all as JSON. Nothing is written to a database.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from failure_anatomy import describe, record_episodes

from tasrp.algos import observation_geometry as obs_geo
from tasrp.config import VALIDATION_PROTOCOL, VALIDATION_SCENARIOS, RunConfig, make_run_config
from tasrp.env import layout_index as idx

VARIANTS = ("plain", "residual", "direction")
ATTITUDE_GAINS = (0.24, 0.034)  # torque command per rad of tilt error, per rad/s of body rate
VELOCITY_GAIN = 2.0  # 1/s: commanded acceleration per m/s of velocity error
MAX_LATERAL_ACCEL = 5.0  # m/s^2
TEAMMATE_RANGE = 0.6  # m: the teammate repels inside it, linearly to MAX_LATERAL_ACCEL at 0


def scripted_pursuer(
    config: RunConfig, variant: str, speed: float, accel: float
) -> Callable[[Any, jax.Array], jax.Array]:
    """apply(_, obs [B, 2, 55]) -> actions [B, 2, 4] (thrust, roll, pitch, yaw), from the
    observation alone (body frame, Eq. 5)."""
    env, tasrp = config.env, config.tasrp
    kp, kd = ATTITUDE_GAINS

    def apply(_: Any, obs: jax.Array) -> jax.Array:
        velocity = obs[..., idx.SELF_VEL] * env.obs_velocity_scale
        rates = obs[..., idx.SELF_ANGVEL] * env.obs_angvel_scale
        down = obs[..., idx.SELF_GRAVITY]
        to_target = obs[..., idx.TARGET_POS] * env.obs_position_scale
        distance = jnp.linalg.norm(to_target, axis=-1, keepdims=True)
        command = to_target * jnp.minimum(speed / jnp.maximum(distance, 1e-6), VELOCITY_GAIN)
        wanted = VELOCITY_GAIN * (command - velocity)
        # Keep off the teammate, so that pursuer collisions do not end the episodes first.
        to_mate = obs[..., idx.TEAM_POS] * env.obs_position_scale
        gap = jnp.linalg.norm(to_mate, axis=-1, keepdims=True)
        push = MAX_LATERAL_ACCEL * jnp.clip(1.0 - gap / TEAMMATE_RANGE, 0.0, 1.0)
        wanted = wanted - push * to_mate / jnp.maximum(gap, 1e-6)
        risk = obs_geo.explicit_risk(obs, env, tasrp)[..., None]
        teacher = obs_geo.teacher_residual(obs, env, tasrp)  # (roll, pitch) = (-d_y, d_x)
        if variant == "direction":
            lateral = jnp.stack([teacher[..., 1], -teacher[..., 0]], axis=-1) / tasrp.teacher_max
            wanted = wanted.at[..., :2].add(accel * risk * lateral)
        horizontal = jnp.linalg.norm(wanted[..., :2], axis=-1, keepdims=True)
        scale = jnp.minimum(1.0, MAX_LATERAL_ACCEL / jnp.maximum(horizontal, 1e-6))
        wanted = jnp.concatenate([wanted[..., :2] * scale, wanted[..., 2:]], axis=-1)
        force = wanted - env.gravity * down  # specific thrust wanted, body frame
        axis = force / jnp.linalg.norm(force, axis=-1, keepdims=True)
        roll = -kp * axis[..., 1] - kd * rates[..., 0]
        pitch = kp * axis[..., 0] - kd * rates[..., 1]
        yaw = -kd * rates[..., 2]
        weight_share = force[..., 2] / (env.thrust_to_weight * env.gravity)  # Eq. 2 inverted
        thrust = (2.0 * weight_share - 1.0) / env.thrust_scale
        actions = jnp.stack([thrust, roll, pitch, yaw], axis=-1)
        if variant == "residual":
            actions = actions.at[..., 1:3].add(tasrp.alpha_max * risk * teacher)
        return jnp.clip(actions, -1.0, 1.0)

    return apply


def summary(numbers: dict[str, Any]) -> dict[str, Any]:
    """The few numbers printed per variant and scenario."""
    crash = numbers["crash_obstacle"]
    return {
        "obstacle": crash["episodes"],
        "obstacle_before_2s": round(crash["share_of_episodes_before_2s"], 3),
        "obstacle_time_s": crash["time_s"],
        "boundary": numbers["crash_boundary"]["episodes"],
        "collision": numbers["collision_uav"]["episodes"],
        "one_inside_capture": round(numbers["share_of_live_steps_one_inside_capture"], 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--instances", type=int, default=256, help="episodes per scenario")
    parser.add_argument("--speed", type=float, default=1.0, help="commanded speed, m/s")
    parser.add_argument("--accel", type=float, default=4.0,
                        help="`direction`: m/s^2 at the teacher's full magnitude")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--out", type=Path, help="write the numbers as JSON here")
    args = parser.parse_args(argv)
    if args.instances < 1 or args.speed <= 0 or args.accel < 0:
        print("error: --instances and --speed must be positive, --accel not negative",
              file=sys.stderr)
        return 2
    config = make_run_config(
        "tasrp",
        eval={"protocol": VALIDATION_PROTOCOL, "rounds": 1, "instances": args.instances,
              "scenarios": list(VALIDATION_SCENARIOS)},
    )
    results: dict[str, Any] = {}
    for variant in args.variants:
        apply = jax.jit(scripted_pursuer(config, variant, args.speed, args.accel))
        for scenario in VALIDATION_SCENARIOS:
            numbers = describe(record_episodes(config, None, scenario, apply), config)
            results[f"{variant} {scenario}"] = numbers
            print(variant, scenario, json.dumps(summary(numbers)), flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
