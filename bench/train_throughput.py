"""Training throughput: env steps/s of whole iterations (rollout + GAE + update), and its share
of the ceiling set by the physics and network-update rates measured in the same run (SPEC §8).

For each env count: the jitted chunk of `--chunk` iterations (S seeds vmapped with `--seeds`)
is compiled first (compile time reported apart), then timed; the environment alone (H batched
env steps, actions fixed at hover) and the algorithm's update alone (on a real batch of the
same size) are timed too. ceiling_share = (t_env + t_update) / t_iteration: 1 means the loop
adds nothing to physics plus learning. Each figure is the best of `--repeats` timed calls.

    python -m bench.train_throughput --algorithm tasrp --num-envs 1024 16384 --seeds 1
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.common import peak_memory_mib, provenance, write_result
from tasrp.algos.rollout import build_batch, collect_rollout
from tasrp.config import ALGORITHM_NAMES, make_run_config
from tasrp.training.train import Trainer, seed_key


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def measure(
    algorithm: str, num_envs: int, seeds: int, chunk: int, repeats: int, ceiling: bool = True
) -> dict:
    config = make_run_config(algorithm, train={"num_envs": num_envs})
    trainer = Trainer(config)
    program = trainer.program
    horizon = config.train.rollout_length
    per_seed = seeds > 1
    if per_seed:
        state = trainer.init_batch(
            [config] * seeds, jnp.stack([seed_key(s) for s in range(seeds)])
        )
    else:
        state = trainer.init(seed_key(0))
    jax.block_until_ready(state)

    start = time.perf_counter()
    compiled = trainer.chunk_function(chunk, per_seed).lower(state).compile()
    compile_s = time.perf_counter() - start
    state, _ = compiled(state)  # one untimed call: allocations settle
    t_chunk = best_time(lambda: compiled(state), repeats)
    t_iteration = t_chunk / chunk
    steps = seeds * num_envs * horizon
    row = {
        "num_envs": num_envs,
        "seeds": seeds,
        "rollout": horizon,
        "env_steps_per_s": steps / t_iteration,
        "iteration_ms": 1e3 * t_iteration,
        "compile_s": compile_s,
        "peak_gpu_mib": peak_memory_mib(),
    }
    if not ceiling:
        return row

    # The pieces, on one seed.
    single = trainer.member_states(state)[0] if per_seed else state
    hover = jnp.zeros((num_envs, 2, 4)).at[..., 0].set(config.env.hover_command)

    @jax.jit
    def env_only(env_state):
        def body(carry, _):
            return program.batched_env.step(carry, hover), None

        return jax.lax.scan(body, env_state, None, length=horizon)[0]

    @jax.jit
    def one_batch(train_state):
        _, transitions, _ = collect_rollout(
            program.batched_env,
            program.algorithm,
            train_state.learner.actor_params,
            train_state.normalizers.obs,
            train_state.env_state,
            train_state.key,
            horizon,
        )
        return build_batch(
            program.algorithm,
            train_state.learner.critic_params,
            train_state.normalizers,
            transitions,
            config.train,
        )[0]

    update = jax.jit(program.algorithm.update)
    batch = one_batch(single)
    jax.block_until_ready(env_only(single.env_state))
    jax.block_until_ready(update(single.learner, batch, single.key))
    t_env = best_time(lambda: env_only(single.env_state), repeats)
    t_update = best_time(lambda: update(single.learner, batch, single.key), repeats)

    return row | {
        "env_only_ms": 1e3 * t_env * seeds,
        "update_only_ms": 1e3 * t_update * seeds,
        "ceiling_share": seeds * (t_env + t_update) / t_iteration,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="tasrp", choices=ALGORITHM_NAMES)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--chunk", type=int, default=10, help="iterations per jitted call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--name", default=None, help="result file stem")
    parser.add_argument(
        "--no-ceiling",
        dest="ceiling",
        action="store_false",
        help="skip timing the env and the update alone (three fewer compiles per size)",
    )
    args = parser.parse_args()
    header = {
        "benchmark": "train_throughput",
        **provenance(),
        "algorithm": args.algorithm,
        "chunk": args.chunk,
    }
    rows = []
    for num_envs in args.num_envs:
        rows.append(
            measure(args.algorithm, num_envs, args.seeds, args.chunk, args.repeats, args.ceiling)
        )
        # Written after every size, so a time limit that cuts a later size keeps the earlier.
        write_result(args.name or f"train_throughput_{args.algorithm}", {**header, "rows": rows})


if __name__ == "__main__":
    main()
