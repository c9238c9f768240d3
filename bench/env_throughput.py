"""Environment step rate against the bare MJX step of the same model (issue 2 benchmark).

For each env count: the bare MJX pipeline step (two physics steps, the same ctrl every
step) and the full environment step (observation, layouts, target, noise, rewards,
auto-reset) under `lax.scan` of 24 actions, as the training rollout runs it. Compile
time is excluded; each figure is the best of `--repeats` timed calls.

    python bench/env_throughput.py --envs 1024 4096 16384 65536 --scenario mixed
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.common import peak_memory_mib, provenance, write_result
from tasrp.env import make_env
from tasrp.env.batched import BatchedPursuitEnv

ROLLOUT = 24


def best_time(fn, arg, repeats: int) -> float:
    jax.block_until_ready(fn(arg))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - start)
    return min(times)


def measure(
    num_envs: int,
    scenario: str,
    noise: str,
    repeats: int,
    per_env_reset: bool,
    reset_slots: int | None = None,
) -> dict[str, float]:
    env = make_env(scenario=scenario, noise=noise)
    batched = BatchedPursuitEnv(env, num_envs, reset_slots)
    state = jax.jit(batched.reset)(jax.random.PRNGKey(0))
    # Random actions around hover, so that envs crash and reset at a realistic rate.
    noise_key = jax.random.PRNGKey(1)
    base = jnp.array([env.params.hover_command, 0.0, 0.0, 0.0])

    def actions(t):
        return base + 0.3 * jax.random.normal(jax.random.fold_in(noise_key, t), (num_envs, 2, 4))

    @jax.jit
    def bare(pipeline_state):
        ctrl = jnp.tile(jnp.array([0.027 * 9.81, 0.0, 0.0, 0.0]), (num_envs, 2))

        def body(ps, _):
            return jax.vmap(env.pipeline_step)(ps, ctrl), None

        return jax.lax.scan(body, pipeline_state, None, ROLLOUT)[0]

    @jax.jit
    def full(st):
        def body(carry, t):
            nxt = batched.step(carry, actions(t))
            return nxt, nxt.done.sum()

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))

    @jax.jit
    def per_env(st):
        def body(carry, t):
            nxt = jax.vmap(env.step)(carry, actions(t))
            return nxt, nxt.done.sum()

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))

    steps = num_envs * ROLLOUT
    t_bare = best_time(bare, state.pipeline_state, repeats)
    t_full = best_time(full, state, repeats)
    resets = float(full(state)[1].sum()) / steps
    row = {
        "num_envs": num_envs,
        "reset_slots": batched.reset_slots,
        "bare_mjx_steps_per_s": steps / t_bare,
        "env_steps_per_s": steps / t_full,
        "ratio_to_bare": t_bare / t_full,
        "done_fraction_per_step": resets,
        "peak_gpu_mib": peak_memory_mib(),
    }
    if per_env_reset:
        row["env_vmap_autoreset_steps_per_s"] = steps / best_time(per_env, state, repeats)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    parser.add_argument("--scenario", default="mixed")
    parser.add_argument("--noise", default="clean")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--name", default="env_throughput")
    parser.add_argument(
        "--reset-slots",
        type=int,
        nargs="+",
        default=[0],
        help="compacted reset slots to try per size (0: the env's default, max(4, B/32))",
    )
    parser.add_argument(
        "--per-env-reset",
        action="store_true",
        help="also time vmap(env.step), every env drawing its reset layout each step",
    )
    args = parser.parse_args()
    header = {
        "benchmark": "env_throughput",
        **provenance(),
        "scenario": args.scenario,
        "noise": args.noise,
        "rollout": ROLLOUT,
    }
    rows = []
    for n in args.envs:
        for slots in args.reset_slots:
            options = (args.scenario, args.noise, args.repeats, args.per_env_reset, slots or None)
            rows.append(measure(n, *options))
        # Written after every size, so a time limit that cuts a later size keeps the earlier.
        write_result(args.name, {**header, "rows": rows})


if __name__ == "__main__":
    main()
