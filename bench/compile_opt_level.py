"""XLA CPU compile and run time of a training chunk at LLVM optimisation levels (why
`make test` passes `--xla_backend_optimization_level=1`).

Each level runs in a fresh process, since XLA reads its flags once. There the training init
(one batched reset, whose compile is mostly the layout draw) and a chunk of `--iterations`
iterations are compiled and timed apart, the chunk is timed again compiled, and a checksum
of the learner after both chunks is kept: equal checksums mean the level changed nothing
in the floats of this program.

    python -m bench.compile_opt_level --algorithm tasrp mappo --levels 3 1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from bench.common import provenance, write_result


def measure_here(algorithm: str, num_envs: int, iterations: int) -> dict:
    """Compile and run times in this process (its XLA flags already set)."""
    import tasrp  # noqa: F401  (adds the CPU hang flag to XLA_FLAGS before jax starts)

    # isort: split
    import jax
    import numpy as np

    from tasrp.config import make_run_config
    from tasrp.training.train import Trainer, seed_key

    config = make_run_config(
        algorithm, scenario="random",
        train={"num_envs": num_envs, "rollout_length": 24, "hidden_sizes": [64, 64],
               "total_env_steps": num_envs * 24 * 2 * iterations},
    )
    trainer = Trainer(config)
    start = time.perf_counter()
    state = jax.block_until_ready(trainer.init(seed_key(0)))
    init_s = time.perf_counter() - start
    start = time.perf_counter()
    state, _ = jax.block_until_ready(trainer.run_chunk(state, iterations))
    first_s = time.perf_counter() - start
    start = time.perf_counter()
    state, _ = jax.block_until_ready(trainer.run_chunk(state, iterations))
    run_s = time.perf_counter() - start
    checksum = sum(float(np.sum(np.asarray(x, np.float64))) for x in jax.tree.leaves(state.learner))
    return {
        "init_compile_s": init_s,
        "chunk_compile_s": first_s - run_s,
        "chunk_run_s": run_s,
        "learner_checksum": f"{checksum:.10e}",
    }


def measure_level(algorithm: str, level: int, num_envs: int, iterations: int) -> dict:
    """`measure_here` in a fresh process under `--xla_backend_optimization_level=level`
    (and the CPU hang flag, which `import tasrp` adds)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": "",
           "XLA_FLAGS": f"--xla_backend_optimization_level={level}"}
    code = (
        "import json; from bench.compile_opt_level import measure_here; "
        f"print(json.dumps(measure_here({algorithm!r}, {num_envs}, {iterations})))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", nargs="+", default=["tasrp", "mappo"])
    parser.add_argument("--levels", type=int, nargs="+", default=[3, 1])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=10)
    args = parser.parse_args()
    rows = []
    for algorithm in args.algorithm:
        for level in args.levels:
            row = {"algorithm": algorithm, "opt_level": level,
                   **measure_level(algorithm, level, args.num_envs, args.iterations)}
            print(row, flush=True)
            rows.append(row)
    result = {**provenance(), "benchmark": "compile_opt_level", "num_envs": args.num_envs,
              "iterations": args.iterations, "rows": rows}
    write_result("compile_opt_level", result)


if __name__ == "__main__":
    main()
