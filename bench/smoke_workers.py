"""CPU time of the smoke grid with one and with two workers (why tests/conftest.py's smoke
fixture runs `tasrp run experiments/smoke.yaml --workers 1`).

Each worker count runs `tasrp run` in a fresh folder with a fresh, empty persistent compile
cache and the flags `make test` uses, and gives the wall time, the CPU time of `tasrp run`
and its workers (user + system, from the OS), and a digest of every evaluation row: equal
digests mean the worker count changed no result.

    python -m bench.smoke_workers --workers 2 1
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import provenance, write_result

ROOT = Path(__file__).resolve().parents[1]
SMOKE_GRID = ROOT / "experiments" / "smoke.yaml"


def evaluation_digest(db: Path) -> str:
    """sha256 over every evaluation row of `db` (algorithm, scenario, round, all rates and
    returns), in a fixed order."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as connection:
        rows = connection.execute(
            "SELECT r.algorithm, r.seed, e.* FROM evaluations e JOIN runs r ON r.id = e.run_id "
            "ORDER BY r.algorithm, r.seed, e.scenario, e.round"
        ).fetchall()
    # The evaluation's own id and run id depend on claim order, not on the result.
    return hashlib.sha256(repr([row[:2] + row[4:] for row in rows]).encode()).hexdigest()[:16]


def measure(workers: int) -> dict:
    """One `tasrp run` of the smoke grid with `workers` workers, in a fresh folder."""
    folder = Path(tempfile.mkdtemp(prefix=f"smoke-workers-{workers}-"))
    cache = folder / "jax-cache"
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(cache),
           "XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=false "
                        "--xla_backend_optimization_level=1"}
    tasrp = Path(sys.executable).with_name("tasrp")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(
        [str(tasrp), "run", str(SMOKE_GRID), "--db", "results.db", "--workers", str(workers),
         "--json"], cwd=folder, env=env, check=True, capture_output=True,
    )
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    digest = evaluation_digest(folder / "results.db")
    shutil.rmtree(folder)
    return {"workers": workers, "wall_s": wall, "cpu_s": cpu, "evaluation_digest": digest}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[2, 1])
    args = parser.parse_args()
    rows = []
    for workers in args.workers:
        rows.append(measure(workers))
        print(rows[-1], flush=True)
    write_result("smoke_grid_workers_cpu",
                 {**provenance(), "benchmark": "smoke_workers", "rows": rows})


if __name__ == "__main__":
    main()
