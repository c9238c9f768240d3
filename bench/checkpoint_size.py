"""Sizes of a run's checkpoint parts at the paper's sizes, and what a run batch in flight
carries between device commands: the numbers behind scripts/device_state.py dropping the
env state.

For each algorithm, the paper's config (`make_run_config(algorithm)`: 1,024 envs, hidden
sizes [256, 256]) trains `--iterations` iterations on this machine (optimiser moments set,
envs mid-episode, as in flight) and `tasrp.training.job.save_member` writes its two files:
`latest.msgpack` (the state without its env state) and `envs.msgpack` (the env state). Each
is measured raw and gzip-compressed at level 9, as the packed state's tar.gz stores it. The
batch rows give M members' compressed checkpoints with and without the env state, against
what the 64 MiB carry leaves beside the wheels (`.whl/`, `scripts/fetch_gpu_wheels.sh`) and
the tracked tree.

    python -m bench.checkpoint_size --algorithm tasrp mappo --batches 1 6 16 21
"""

from __future__ import annotations

import argparse
import gzip
import subprocess
import tempfile
from pathlib import Path

from bench.common import provenance, write_result

CARRY_BYTES = 64 * 2**20


def measure(algorithm: str, iterations: int) -> dict[str, int]:
    """Raw and gzipped bytes of the two checkpoint files of one paper-config run."""
    import tasrp  # noqa: F401  (adds the CPU hang flag to XLA_FLAGS before jax starts)

    # isort: split
    from tasrp.config import make_run_config
    from tasrp.training.job import checkpoint_path, envs_path, save_member
    from tasrp.training.train import Trainer, seed_key

    config = make_run_config(algorithm)
    trainer = Trainer(config)
    state, _ = trainer.run_chunk(trainer.init(seed_key(0)), iterations)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        save_member(folder, state)
        sizes = {}
        for name, path in (("kept", checkpoint_path(folder)), ("envs", envs_path(folder))):
            data = path.read_bytes()
            sizes[f"{name}_bytes"] = len(data)
            sizes[f"{name}_gzip_bytes"] = len(gzip.compress(data, compresslevel=9))
    return {"num_envs": config.train.num_envs, **sizes}


def tracked_tree_bytes() -> int:
    """Bytes of the files git tracks (the tree a device command carries)."""
    names = subprocess.run(
        ["git", "ls-files", "-z"], capture_output=True, check=True
    ).stdout.decode().split("\0")
    return sum(Path(name).stat().st_size for name in names if name and Path(name).is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", nargs="+", default=["tasrp", "mappo"])
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 6, 16, 21])
    args = parser.parse_args()
    wheels = sum(p.stat().st_size for p in Path(".whl").glob("*") if p.is_file())
    tree = tracked_tree_bytes()
    left = CARRY_BYTES - wheels - tree
    rows = []
    for algorithm in args.algorithm:
        sizes = measure(algorithm, args.iterations)
        for members in args.batches:
            kept = members * sizes["kept_gzip_bytes"]
            whole = members * (sizes["kept_gzip_bytes"] + sizes["envs_gzip_bytes"])
            rows.append({
                "algorithm": algorithm, **sizes, "members": members,
                "batch_kept_gzip_bytes": kept, "batch_with_envs_gzip_bytes": whole,
                "kept_fits_carry": kept <= left, "with_envs_fits_carry": whole <= left,
            })
    write_result("checkpoint_size_cpu", {
        **provenance(), "iterations": args.iterations, "wheels_bytes": wheels,
        "tracked_tree_bytes": tree, "carry_left_bytes": left, "rows": rows,
    })


if __name__ == "__main__":
    main()
