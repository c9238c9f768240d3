"""What a trained TASRP policy's gate does for its safety: a CPU diagnostic (issue 30).

Re-runs a finished TASRP run's stored policy (its `policy` artifact, as `tasrp evaluate`
does) on the validation protocol's episodes in four variants, three that differ only in the
gate and one with the teacher in place of the safety head, all on the same episodes:

- `learned`: the policy as trained;
- `open`: the base gate held at 1, so the fusion weight is alpha = alpha_max r (Eq. 24) and
  the safety residual acts in full wherever the explicit risk r is above 0;
- `shut`: the base gate held at 0, so alpha = 0 and the tracking head flies alone (Eq. 22
  without its residual);
- `teacher`: the tracking head with the teacher's residual in place of the safety head's,
  gated by the explicit risk alone: mu_trk + M(alpha_max r delta_tea) (Eqs. 22-28 with
  delta_raw = delta_tea and base gate 1): what the residual branch could add if it had
  learnt exactly the teacher.

The gate is held by moving the gate head's bias by +-GATE_SHIFT (the base gate is then 1 in
float32, or below 1e-16); nothing else in the policy changes. Per variant and scenario it prints
the success, obstacle-crash, boundary-crash and inter-UAV collision rates of the episodes.

    JAX_PLATFORMS=cpu python scripts/gate_probe.py --db registry/calibration.db \
        --runs 22 17 --instances 256 --out /tmp/gate.json

Nothing is written to the database.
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

from tasrp.algos import observation_geometry as obs_geo
from tasrp.config import VALIDATION_PROTOCOL, VALIDATION_SCENARIOS, RunConfig
from tasrp.env.geometry import embed_roll_pitch
from tasrp.platform.reevaluate import ReevaluationError, evaluation_protocol, find_policy
from tasrp.store.database import open_database
from tasrp.training.evaluate import ScenarioEvaluator
from tasrp.training.train import PolicyParams, load_policy_file, make_policy_apply

GATE_SHIFT = 40.0
VARIANTS = {"learned": 0.0, "open": GATE_SHIFT, "shut": -GATE_SHIFT}


def gate_variants(policy: PolicyParams) -> dict[str, PolicyParams]:
    """The policy's gate variants by VARIANTS' names: the gate head's bias shifted by 0,
    +GATE_SHIFT and -GATE_SHIFT."""
    params = policy.actor_params["params"]
    variants = {}
    for name, shift in VARIANTS.items():
        gate = {**params["gate"], "bias": params["gate"]["bias"] + shift}
        variants[name] = policy._replace(actor_params={"params": {**params, "gate": gate}})
    return variants


def teacher_apply(
    config: RunConfig, policy_apply: Callable[[Any, jax.Array], jax.Array]
) -> Callable[[Any, jax.Array], jax.Array]:
    """apply(params, obs [..., A, 55]) -> policy_apply's mean plus M(alpha_max r delta_tea)
    [..., A, 4]; given the `shut` variant's params, the tracking head with the teacher's
    residual."""
    env, tasrp = config.env, config.tasrp

    def apply(params: Any, obs: jax.Array) -> jax.Array:
        risk = obs_geo.explicit_risk(obs, env, tasrp)[..., None]
        teacher = obs_geo.teacher_residual(obs, env, tasrp)
        return policy_apply(params, obs) + embed_roll_pitch(tasrp.alpha_max * risk * teacher)

    return jax.jit(apply)


def rates(stats: Any) -> dict[str, float]:
    """Success and failure rates of the episodes in EpisodeStats `[rounds, instances]`."""
    return {
        "success": float(np.mean(stats.captured_any)),
        "obstacle_crash": float(np.mean(stats.crash_obstacle)),
        "boundary_crash": float(np.mean(stats.crash_boundary)),
        "collision": float(np.mean(stats.collision_uav)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True, help="database URL or SQLite path")
    parser.add_argument("--runs", nargs="+", required=True, help="TASRP run ids with a policy")
    parser.add_argument("--instances", type=int, default=256, help="episodes per scenario")
    parser.add_argument("--scenarios", nargs="+", default=list(VALIDATION_SCENARIOS))
    parser.add_argument("--out", type=Path, help="write the numbers as JSON here")
    args = parser.parse_args(argv)
    database = open_database(args.db, upgrade=False, must_exist=True)
    results: dict[str, Any] = {}
    for ref in args.runs:
        try:
            found = find_policy(database, ref, Path.cwd())
            protocol = evaluation_protocol(found.config, rounds=1, instances=args.instances,
                                           scenarios=tuple(args.scenarios),
                                           protocol=VALIDATION_PROTOCOL)
        except ReevaluationError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        if not found.config.algorithm.startswith("tasrp"):
            print(f"error: run {found.run_id} is {found.config.algorithm}, not TASRP",
                  file=sys.stderr)
            return 2
        config = dataclasses.replace(found.config, eval=protocol)
        variants = gate_variants(load_policy_file(found.policy_path, config))
        policy_apply = make_policy_apply(config)
        evaluator = ScenarioEvaluator(config, policy_apply)
        evaluators = dict.fromkeys(variants, evaluator)
        evaluators["teacher"] = ScenarioEvaluator(config, teacher_apply(config, policy_apply))
        variants["teacher"] = variants["shut"]
        for scenario in args.scenarios:
            # One variant at a time: the CPU hangs on evaluations of several policies at
            # these sizes (SPEC section 9), and the episodes are the same for each.
            for name, variant in variants.items():
                stats, _, _ = evaluators[name].episodes(scenario, variant)
                key = f"run {found.run_id} {scenario} {name}"
                results[key] = rates(stats)
                print(key, json.dumps(results[key]), flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
