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

import json
import sys
from collections.abc import Callable
from typing import Any

import jax
from failure_anatomy import probe_parser, stored_policy

from tasrp.algos import observation_geometry as obs_geo
from tasrp.config import RunConfig
from tasrp.contract import EvaluationRow
from tasrp.env.geometry import embed_roll_pitch
from tasrp.platform.reevaluate import ReevaluationError
from tasrp.store.database import open_database
from tasrp.training.evaluate import ScenarioEvaluator
from tasrp.training.train import PolicyParams, make_policy_apply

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


def rates(row: EvaluationRow) -> dict[str, float]:
    """Success and failure rates of one evaluation round (`round_metrics`'s row); collision:
    the share of its episodes that ended in one."""
    return {
        "success": row.success_rate,
        "obstacle_crash": row.obstacle_crash_rate,
        "boundary_crash": row.boundary_crash_rate,
        "collision": row.inter_uav_collisions / row.instances,
    }


def main(argv: list[str] | None = None) -> int:
    parser = probe_parser(__doc__.split("\n\n")[0], "TASRP run ids with a policy", 256)
    args = parser.parse_args(argv)
    database = open_database(args.db, upgrade=False, must_exist=True)
    results: dict[str, Any] = {}
    for ref in args.runs:
        try:
            run_id, config, policy = stored_policy(database, ref, args.instances, args.scenarios)
        except ReevaluationError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        if not config.algorithm.startswith("tasrp"):
            print(f"error: run {run_id} is {config.algorithm}, not TASRP", file=sys.stderr)
            return 2
        policy_apply = make_policy_apply(config)
        evaluator = ScenarioEvaluator(config, policy_apply)
        gates = gate_variants(policy)
        teacher = ScenarioEvaluator(config, teacher_apply(config, policy_apply))
        variants = [(name, evaluator, params) for name, params in gates.items()]
        variants.append(("teacher", teacher, gates["shut"]))
        for scenario in args.scenarios:
            # One variant at a time: the CPU hangs on evaluations of several policies at
            # these sizes (SPEC section 9), and the episodes are the same for each.
            for name, variant_evaluator, params in variants:
                [row], _ = variant_evaluator.scenario(scenario, params)
                key = f"run {run_id} {scenario} {name}"
                results[key] = rates(row)
                print(key, json.dumps(results[key]), flush=True)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
