"""How much the teacher's loss weighs in TASRP's actor update: a CPU diagnostic (issue 30).

Trains a TASRP run from scratch (today's defaults, `--envs` envs, seed 0) and every `--every`
iterations takes one real rollout of the current policy, builds its batch as training does
(`build_batch`, advantages normalised as `ppo_update` does) and differentiates each term of
Eq. 36 on the batch's first minibatch separately: the reward surrogate (Eq. 33), lambda_c times
the cost surrogate (Eq. 34) and L_aux (Eq. 29). Per actor part (the safety, gate and tracking
heads and the shared encoder) it prints the gradient norms and the cosine between L_aux's
gradient and the surrogates' sum, with lambda_c and the raw advantages' standard deviations.

    JAX_PLATFORMS=cpu python scripts/teacher_gradient_probe.py --envs 256 --iterations 1000 \\
        --every 25 --out /tmp/teacher_gradients.json

Nothing is written to a database. Adam scales each parameter's step by its own gradient's
size, so what decides where a head goes is each term's share of its mean gradient.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from tasrp.algos import observation_geometry as obs_geo
from tasrp.algos.ppo import first_minibatch, surrogate_terms
from tasrp.algos.rollout import build_batch, collect_rollout
from tasrp.algos.tasrp import auxiliary_loss
from tasrp.config import RunConfig, make_run_config
from tasrp.training.train import Trainer, TrainState, seed_key

PARTS = ("safety", "gate", "tracking", "encoder")


def _cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.dot(a, b) / (jnp.linalg.norm(a) * jnp.linalg.norm(b) + 1e-12)


def make_probe(trainer: Trainer) -> Any:
    """The jitted `state -> numbers` of one probe point (the module docstring's list)."""
    config: RunConfig = trainer.config
    program, algorithm = trainer.program, trainer.algorithm
    train, tasrp, env = config.train, config.tasrp, config.env

    def probe(state: TrainState) -> dict[str, Any]:
        rollout_key, shuffle_key = jax.random.split(state.key)
        learner = state.learner
        _, transitions, _ = collect_rollout(
            program.batched_env, algorithm, learner.actor_params, state.normalizers.obs,
            state.env_state, rollout_key, train.rollout_length,
        )  # fmt: skip
        batch, _ = build_batch(algorithm, learner.critic_params, state.normalizers, transitions,
                               train)  # fmt: skip
        minibatch = first_minibatch(batch, shuffle_key, train.num_minibatches)
        teacher = obs_geo.teacher_residual(minibatch.obs, env, tasrp)

        def terms(params: Any) -> dict[str, jax.Array]:
            output = algorithm.policy(params, minibatch.obs_norm, minibatch.obs)
            surrogates = surrogate_terms(output, minibatch, train.clip_eps)
            return {
                "reward": surrogates.reward_loss,
                "cost": learner.lagrange * surrogates.cost_loss,
                "aux": auxiliary_loss(output.extras["residual"], teacher, tasrp.aux_weight),
            }

        grads = jax.jacrev(terms)(learner.actor_params)  # {term: gradient tree}
        numbers: dict[str, Any] = {
            "lambda_c": learner.lagrange,
            "reward_advantage_std": jnp.std(batch.reward_advantage),
            "cost_advantage_std": jnp.std(batch.cost_advantage),
        }
        for part in PARTS:
            vectors = {name: ravel_pytree(grad["params"][part])[0] for name, grad in grads.items()}
            numbers[part] = {
                **{f"{name}_norm": jnp.linalg.norm(v) for name, v in vectors.items()},
                "cos_aux_surrogates": _cosine(vectors["aux"], vectors["reward"] + vectors["cost"]),
            }
        return numbers

    return jax.jit(probe)


def run(envs: int, iterations: int, every: int, train: dict[str, Any] | None = None
        ) -> list[dict[str, Any]]:  # fmt: skip
    """The probe points of a TASRP run at `envs` envs, at iterations 0, every, ... below
    `iterations` (`train` overrides further train fields)."""
    config = make_run_config("tasrp", train={"num_envs": envs, **(train or {})})
    trainer = Trainer(config)
    probe = make_probe(trainer)
    state = trainer.init(seed_key(0))
    points = []
    for iteration in range(0, iterations, every):
        if iteration:
            state, _ = trainer.run_chunk(state, every)
        numbers = jax.tree_util.tree_map(float, jax.device_get(probe(state)))
        points.append({"iteration": iteration, **numbers})
        print(json.dumps(points[-1]), flush=True)
    return points


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--out", type=Path, help="write the probe points as JSON here")
    args = parser.parse_args(argv)
    if min(args.envs, args.iterations, args.every) < 1:
        print("error: --envs, --iterations and --every must be at least 1", file=sys.stderr)
        return 2
    points = run(args.envs, args.iterations, args.every)
    if args.out:
        args.out.write_text(json.dumps(points, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
