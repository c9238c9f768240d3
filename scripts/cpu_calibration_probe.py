"""A small CPU stand-in for a calibration run: train one algorithm with or without the second
calibration's switches (or another per-step cost weight), then describe how its final policy
fails (`failure_anatomy`).

Not a calibration (issue 30's is on the GPU at 5e7 transitions and 1,024 envs): a probe of
whether a switch moves the failure mechanisms the first calibration showed, at a budget this
machine trains in minutes. Nothing is written to a database.

    JAX_PLATFORMS=cpu python scripts/cpu_calibration_probe.py mappo --steps 6e6 \
        --forfeit --agent-id --out probe.json

Prints the iterations as they finish, then one line per scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from failure_anatomy import describe, record_episodes

from tasrp.config import (
    ALGORITHM_NAMES,
    VALIDATION_PROTOCOL,
    VALIDATION_SCENARIOS,
    ConfigError,
    make_run_config,
)
from tasrp.env.params import EnvParams
from tasrp.training.train import Trainer, seed_key

CHUNK = 50  # iterations per jitted chunk


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("algorithm", choices=ALGORITHM_NAMES)
    parser.add_argument("--steps", type=float, default=6e6, help="transitions to train")
    parser.add_argument("--envs", type=int, default=256, help="parallel envs")
    parser.add_argument("--instances", type=int, default=128, help="episodes per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--forfeit", action="store_true", help="env.failure_forfeits_progress")
    parser.add_argument("--agent-id", action="store_true", help="train.actor_agent_id")
    parser.add_argument("--cost-shaping-weight", type=float,
                        default=EnvParams().cost_shaping_weight,
                        help="env.cost_shaping_weight (w of the per-step cost)")
    parser.add_argument("--out", type=Path, help="write the numbers as JSON here")
    args = parser.parse_args(argv)
    try:
        config = make_run_config(
            args.algorithm,
            seed=args.seed,
            env={"failure_forfeits_progress": args.forfeit,
                 "cost_shaping_weight": args.cost_shaping_weight},
            train={"num_envs": args.envs, "total_env_steps": int(args.steps),
                   "actor_agent_id": args.agent_id},
            eval={"protocol": VALIDATION_PROTOCOL, "rounds": 1, "instances": args.instances,
                  "scenarios": list(VALIDATION_SCENARIOS)},
        )
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    trainer = Trainer(config)
    state = trainer.init(seed_key(config.seed))
    iterations = config.train.total_env_steps // config.train.steps_per_iteration
    started, done = time.time(), 0
    while done < iterations:
        count = min(CHUNK, iterations - done)
        state, _ = trainer.run_chunk(state, count)
        done += count
        print(f"iteration {done}/{iterations} after {time.time() - started:.0f} s", flush=True)
    policy = trainer.policy_params(state)
    results = {}
    for scenario in VALIDATION_SCENARIOS:
        numbers = describe(record_episodes(config, policy, scenario), config)
        results[scenario] = numbers
        ends = {k: (numbers[k]["episodes"], round(numbers[k]["share_of_episodes_before_2s"], 3))
                for k in ("collision_uav", "crash_obstacle", "crash_boundary")}
        close = round(numbers["share_of_live_steps_within_d_min"], 3)
        print(scenario, "(episodes, share ending before 2 s):", ends, "within d_min", close,
              flush=True)
    if args.out:
        args.out.write_text(json.dumps({"config": config.to_dict(), "results": results},
                                       indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
