"""Run-batch throughput (issue 31): env steps/s summed over a batch of paper-grid runs
trained as one vmapped program, its iteration time and memory, for several batch sizes.

The members are the paper grids' own configs (experiments/paper-*.yaml, each run once by
config hash): the TASRP family is TASRP, its five ablations and noisy TASRP x 3 seeds
(21 runs of one batch key), ordered seed-major so that a batch of k mixes the variants as
the worker's claim does; MAPPO is its clean and noisy runs x 3 seeds (6). Every program
(one per batch size) is lowered first, compiled side by side on a thread pool, then timed
alone (`bench.update_profile.Pieces`): one untimed chunk, then the median of `--repeats`
chunks of `--chunk` iterations.
Memory per row is XLA's figure for the program (arguments + outputs + temporaries, less
what aliases); the process peak so far is given beside it (rows run in ascending size).

    python -m bench.batch_throughput --family tasrp:1,4,8,16,21 mappo:6 --chunk 10 \
        --compute-dtype float32 bfloat16
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.common import peak_memory_mib, provenance, write_result
from bench.update_profile import Pieces
from tasrp.config import COMPUTE_DTYPES, RunConfig, batch_key, make_run_config
from tasrp.platform.grid import load_grid
from tasrp.training.train import Trainer

PAPER_GRIDS = ("paper-main", "paper-noise", "paper-ablation")


def family_members(lead: str, experiments: Path, num_envs: int | None) -> list[RunConfig]:
    """The paper grids' distinct runs of `lead`'s batch key (seed-major), at `num_envs`
    envs per run when given."""
    key = batch_key(make_run_config(lead))
    members: dict[str, RunConfig] = {}
    for name in PAPER_GRIDS:
        for cell in load_grid(experiments / f"{name}.yaml").cells:
            if batch_key(cell.config) == key:
                members.setdefault(cell.config.config_hash(), cell.config)
    configs = sorted(members.values(), key=lambda c: (c.seed, c.algorithm, c.noise))
    return configs if num_envs is None else with_train(configs, num_envs=num_envs)


def with_train(configs: list[RunConfig], **fields: Any) -> list[RunConfig]:
    """`configs` with the train fields `fields` set."""
    return [dataclasses.replace(c, train=dataclasses.replace(c.train, **fields)) for c in configs]


def require_members(lead: str, size: int, configs: list[RunConfig]) -> None:
    """Exit with one line when a batch of `size` asks more members than `configs` holds."""
    if size > len(configs):
        raise SystemExit(f"{lead}: batch {size} asked, the paper grids hold {len(configs)}")


def program_bytes(compiled: Any) -> int | None:
    """XLA's memory for one call of `compiled`: arguments + outputs + temporaries - aliased."""
    try:
        stats = compiled.memory_analysis()
    except (AttributeError, NotImplementedError, RuntimeError):
        return None
    if stats is None:
        return None
    return (
        stats.argument_size_in_bytes
        + stats.output_size_in_bytes
        + stats.temp_size_in_bytes
        - stats.alias_size_in_bytes
    )


def measure_family(
    lead: str, sizes: list[int], configs: list[RunConfig], chunk: int, repeats: int,
    threads: int, compute_dtypes: list[str],
) -> Iterator[dict[str, Any]]:
    """One row per compute dtype and batch size of `lead`'s family, yielded as each is
    measured; every dtype's programs are compiled side by side before any is timed."""
    require_members(lead, max(sizes), configs)
    pieces = Pieces(repeats, threads)
    trainers = {}
    for dtype in compute_dtypes:
        trainer = trainers[dtype] = Trainer(with_train(configs[:1], compute_dtype=dtype)[0])
        function = trainer.chunk_function(chunk, batched=True)
        for size in sizes:
            pieces.add(f"{dtype}/{size}", function, (trainer.state_template(size),))
    pieces.compile_all()

    for dtype in compute_dtypes:
        trainer, members = trainers[dtype], with_train(configs, compute_dtype=dtype)
        steps_per_iteration = trainer.steps_per_iteration
        for size in sorted(sizes):
            state = trainer.init_batch(members[:size])
            timed = pieces.time(f"{dtype}/{size}", state)
            iteration_s = timed.seconds / chunk
            memory = program_bytes(pieces.compiled[f"{dtype}/{size}"])
            row = {
                "family": lead,
                "compute_dtype": dtype,
                "batch": size,
                "members": ", ".join(
                    f"{c.algorithm}/{c.noise}/s{c.seed}" for c in members[:size]
                ),
                "num_envs": members[0].train.num_envs,
                "env_steps_per_s": size * steps_per_iteration / iteration_s,
                "per_run_steps_per_s": steps_per_iteration / iteration_s,
                "iteration_ms": 1e3 * iteration_s,
                "compile_s": timed.compile_s,
                "program_mib": None if memory is None else memory / 2**20,
                "peak_gpu_mib_so_far": peak_memory_mib(),
            }
            del state
            yield row


def parse_family(text: str) -> tuple[str, list[int]]:
    lead, _, sizes = text.partition(":")
    try:
        numbers = sorted({int(size) for size in sizes.split(",")})
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected ALGORITHM:N[,N...]") from None
    if not lead or not numbers or numbers[0] < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected ALGORITHM:N[,N...] with N >= 1")
    return lead, numbers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--family", type=parse_family, nargs="+", default=[("tasrp", [1, 4, 8, 16, 21])],
        help="a batch key's lead algorithm and the batch sizes, e.g. tasrp:1,4,8 mappo:6",
    )
    parser.add_argument("--num-envs", type=int, default=None, help="default: the grids' 1,024")
    parser.add_argument("--chunk", type=int, default=10, help="iterations per timed call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compile-threads", type=int, default=8)
    parser.add_argument("--experiments", type=Path, default=Path("experiments"))
    parser.add_argument(
        "--compute-dtype", nargs="+", choices=COMPUTE_DTYPES, default=["float32"],
        help="train.compute_dtype of the members; several: one row each, compiled together",
    )
    parser.add_argument("--name", default="batch_throughput")
    args = parser.parse_args()
    if min(args.chunk, args.repeats, args.compile_threads) < 1:
        parser.error("--chunk, --repeats and --compile-threads must be >= 1")

    result: dict[str, Any] = {
        **provenance(),
        "benchmark": "batch_throughput",
        "chunk": args.chunk,
        "repeats": args.repeats,
        "matmul_precision": str(jax.config.jax_default_matmul_precision or "default (float32)"),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "rows": [],
    }
    for lead, sizes in args.family:
        configs = family_members(lead, args.experiments, args.num_envs)
        for row in measure_family(
            lead, sizes, configs, args.chunk, args.repeats, args.compile_threads,
            args.compute_dtype,
        ):
            result["rows"].append(row)
            write_result(args.name, result)  # after every row: a cut command keeps them


if __name__ == "__main__":
    main()
