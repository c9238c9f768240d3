"""Does the batched env step finish on this CPU at a given size? (issue 2; SPEC §9)

jaxlib 0.10.x on the CPU hangs for ever in `block_until_ready` (process idle) on some
vmapped MJX programs; SPEC §9's XLA flag, which `import tasrp` sets, avoids it at the sizes
the tests and the quickstart use. This probe runs STEPS batched env steps (hover actions)
under `lax.scan` at NUM_ENVS envs and reports reset, compile and run times, or, after
LIMIT seconds, the stack where it waits, and exits 1.

    python -m bench.cpu_hang_probe 4096 24 --limit 120
    JAX_CPU_ENABLE_ASYNC_DISPATCH=false python -m bench.cpu_hang_probe 4096 1
"""

from __future__ import annotations

import argparse
import faulthandler
import time

import jax
import jax.numpy as jnp

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from tasrp.env import make_env
from tasrp.env.batched import BatchedPursuitEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("num_envs", type=int)
    parser.add_argument("steps", type=int)
    parser.add_argument("--limit", type=int, default=240, help="seconds before giving up")
    args = parser.parse_args()
    faulthandler.dump_traceback_later(args.limit, exit=True)
    env = make_env(scenario="mixed", noise="clean")
    batched = BatchedPursuitEnv(env, args.num_envs)
    hover = jnp.tile(jnp.array([env.params.hover_command, 0.0, 0.0, 0.0]), (args.num_envs, 2, 1))

    def body(state, _):
        state = batched.step(state, hover)
        return state, state.done.sum()

    start = time.perf_counter()
    state = jax.block_until_ready(jax.jit(batched.reset)(jax.random.PRNGKey(0)))
    print(f"reset {time.perf_counter() - start:.1f} s", flush=True)
    start = time.perf_counter()
    program = jax.jit(lambda s: jax.lax.scan(body, s, None, args.steps)).lower(state).compile()
    print(f"compile {time.perf_counter() - start:.1f} s", flush=True)
    start = time.perf_counter()
    jax.block_until_ready(program(state))
    print(f"run {time.perf_counter() - start:.2f} s: {args.steps} steps of {args.num_envs} envs")


if __name__ == "__main__":
    main()
