"""Where workers run: local subprocesses (one per GPU by default) or Ray tasks.

Either way the database stays the source of truth: an executor only starts processes that
claim runs through tasrp.platform.queue, so local workers, Ray tasks and `tasrp worker` processes on
other hosts can serve one queue together.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from tasrp.platform.worker import WorkerOptions, run_worker


class ExecutorUnavailableError(RuntimeError):
    """The requested executor cannot run here (e.g. Ray is not installed)."""


def visible_gpus() -> list[str]:
    """GPU ids this process may use: CUDA_VISIBLE_DEVICES if set, else what nvidia-smi lists."""
    pinned = os.environ.get("CUDA_VISIBLE_DEVICES")
    if pinned is not None:
        return [g.strip() for g in pinned.split(",") if g.strip() and g.strip() != "-1"]
    if shutil.which("nvidia-smi") is None:
        return []
    try:
        listing = subprocess.run(
            ["nvidia-smi", "--query-gpu=index", "--format=csv,noheader"],
            capture_output=True, text=True, timeout=20, check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.strip() for line in listing.splitlines() if line.strip()]


def default_worker_count(gpus: list[str]) -> int:
    """One worker per GPU, or one on a machine without GPUs."""
    return max(1, len(gpus))


def worker_environments(count: int, gpus: list[str], base: dict[str, str]) -> list[dict[str, str]]:
    """Environment of each local worker: pinned round-robin to a GPU where there are GPUs.

    When workers outnumber GPUs, several share a card, so none may preallocate most of its
    memory (XLA_PYTHON_CLIENT_PREALLOCATE=false).
    """
    environments = []
    for index in range(count):
        env = dict(base)
        if gpus:
            env["CUDA_VISIBLE_DEVICES"] = gpus[index % len(gpus)]
            if count > len(gpus):
                env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
        environments.append(env)
    return environments


def device_groups(count: int, gpus: list[str], name: str) -> list[str]:
    """The device group (`tasrp worker --device-group`) of each of `worker_environments`'
    workers: `name` and the GPU it is pinned to, or `name-cpu` for all of them where there
    are no GPUs (they share the CPU). `name` tells this process's groups from another's."""
    if not gpus:
        return [f"{name}-cpu"] * count
    return [f"{name}-gpu{gpus[index % len(gpus)]}" for index in range(count)]


@dataclass
class LocalWorker:
    """A worker subprocess and its log file."""

    process: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]

    def finished(self) -> bool:
        return self.process.poll() is not None

    def close(self) -> None:
        self.log_file.close()


def start_local_workers(
    db_url: str,
    count: int,
    *,
    experiments: Sequence[str],
    checkpoints: Path,
    lease_seconds: float,
    log_dir: Path,
    gpus: list[str] | None = None,
    batch: int | str = 1,
) -> list[LocalWorker]:
    """Start `count` `tasrp worker` subprocesses that claim runs of `experiments` (one or
    several grids' names), logging to `log_dir` (each training run batches of up to
    `batch` runs, or 'auto'), each in the device group of its GPU (`device_groups`).

    The database URL travels in the TASRP_DB environment variable, never on a command
    line, where `ps` would show a password.
    """
    gpus = visible_gpus() if gpus is None else gpus
    log_dir.mkdir(parents=True, exist_ok=True)
    base = {**os.environ, "TASRP_DB": db_url}
    workers = []
    environments = worker_environments(count, gpus, base)
    name = f"{os.uname().nodename}-{os.getpid()}"
    groups = device_groups(count, gpus, name)
    for index, env in enumerate(environments):
        worker_id = f"{name}-w{index}"
        log_path = log_dir / f"{worker_id}.log"
        log_file = log_path.open("ab")
        command = [
            sys.executable, "-m", "tasrp.cli", "worker",
            "--worker-id", worker_id,
            *(arg for name in experiments for arg in ("--experiment", name)),
            "--checkpoints", str(checkpoints),
            "--lease-seconds", str(lease_seconds),
            "--batch", str(batch),
            "--device-group", groups[index],
        ]
        process = subprocess.Popen(
            command, env=env, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        workers.append(LocalWorker(process, log_path, log_file))
    return workers


def import_ray() -> Any:
    """The ray module, or ExecutorUnavailableError with the install command."""
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailableError(
            "--executor ray needs Ray, which is not installed: pip install 'tasrp[ray]'"
        ) from None
    return ray


def _ray_task(options: WorkerOptions) -> dict[str, list[int]]:
    """Body of one Ray task: a worker that claims exactly `options.run_id`."""
    return vars(run_worker(options))


def run_with_ray(
    db_url: str,
    run_ids: list[int],
    *,
    checkpoints: Path,
    lease_seconds: float,
    pending: Any,
    poll_seconds: float = 10.0,
) -> list[dict[str, list[int]]]:
    """Run the queued runs as Ray tasks (`num_gpus=1` each on a cluster with GPUs).

    Connects to the cluster named by RAY_ADDRESS (else starts a local one; the tasks' output
    reaches this process's sys.stdout and sys.stderr). Each task claims
    its run through the queue, so a run another worker holds is skipped, not run twice.
    `pending()` returns the ids still queued; they get a task again (retries after a failure
    or an expired lease) until none is left. Returns each task's worker summary.
    """
    ray = import_ray()
    ray.init(ignore_reinit_error=True)
    gpus = 1 if ray.cluster_resources().get("GPU", 0) >= 1 else 0
    task = ray.remote(num_gpus=gpus, max_retries=0)(_ray_task)

    def submit(run_id: int) -> Any:
        options = WorkerOptions(
            db=db_url,
            worker_id=f"ray-run{run_id}-{os.getpid()}",
            checkpoints=checkpoints,
            lease_seconds=lease_seconds,
            run_id=run_id,
        )
        return task.remote(options)

    in_flight = {submit(run_id): run_id for run_id in run_ids}
    summaries = []
    try:
        while in_flight:
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=poll_seconds)
            for ref in ready:
                in_flight.pop(ref)
                summaries.append(ray.get(ref))
            running = set(in_flight.values())
            for run_id in pending():
                if run_id not in running:
                    in_flight[submit(run_id)] = run_id
    finally:
        # Disconnects (and stops a local cluster) so that no task's log line arrives after
        # the caller stopped routing them.
        ray.shutdown()
    return summaries
