"""One run, as a worker executes it: `execute_run(config, ctx)` (the contract of tasrp.jobs).

    train in chunks -> after each: curves, checkpoint (atomic), heartbeat, progress, stop?
    -> evaluate (tasrp.evaluate) -> trajectories and the final checkpoint as artifacts
    -> evaluation rows

Files in `ctx.checkpoint_dir`: `latest.msgpack` (the whole TrainState, `tasrp.checkpoint`;
its iteration and PRNG key make a resumed run continue exactly as an uninterrupted one) and
`trajectory-<scenario>.npz` (`tasrp.evaluate.save_trajectory`). Everything reaches the
database only through `ctx`; the worker records wall time and outcome itself.
See docs/evaluation.md ("The job").
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

from tasrp.config import EvalConfig, RunConfig
from tasrp.evaluate import evaluate_policy, save_trajectory
from tasrp.jobs import JobContext, JobStopped
from tasrp.train import Trainer, TrainState, load_checkpoint, save_checkpoint, seed_key

CHECKPOINT_NAME = "latest.msgpack"
# The TrainState of the paper's 1,024 envs is 9.2 MB and, at SPEC §8's 6-minute target, a
# chunk lasts about a second, so saving after every chunk would spend much of the run on
# disk writes; a chunk is saved when this much time has passed since the last save, before
# stopping, and at the end of training. A crash loses at most this much training.
CHECKPOINT_EVERY_S = 60.0


def checkpoint_path(checkpoint_dir: Path) -> Path:
    return Path(checkpoint_dir) / CHECKPOINT_NAME


def trajectory_path(checkpoint_dir: Path, scenario: str) -> Path:
    return Path(checkpoint_dir) / f"trajectory-{scenario}.npz"


def chunk_iterations(config: RunConfig) -> int:
    """Iterations per jitted chunk: `train.iterations_per_chunk` if set, else about one
    training-curve interval (at least 1), never more than the whole budget."""
    train = config.train
    if train.iterations_per_chunk > 0:
        size = train.iterations_per_chunk
    else:
        size = round(train.curve_every_env_steps / train.steps_per_iteration)
    return max(1, min(size, train.num_iterations))


@dataclass
class _CachedTrainer:
    trainer: Trainer
    sizes_run: set[int] = field(default_factory=set)  # chunk sizes already compiled


def _program_config(config: RunConfig) -> RunConfig:
    """The part of a config the compiled training programs depend on: the seed only picks
    the initial key and the evaluation protocol is not part of training."""
    return dataclasses.replace(config, seed=0, eval=EvalConfig())


@functools.lru_cache(maxsize=1)
def _cached_trainer(program_config: RunConfig) -> _CachedTrainer:
    """One Trainer per worker process and program: runs that differ only in seed (or
    evaluation protocol) reuse its compiled chunks."""
    return _CachedTrainer(Trainer(program_config))


@dataclass
class Throughput:
    """Env steps per second of training, leaving out chunks that compiled their program
    when any chunk did not (the store shows this figure as the run's throughput)."""

    steady_steps: int = 0
    steady_seconds: float = 0.0
    all_steps: int = 0
    all_seconds: float = 0.0

    def add(self, steps: int, seconds: float, compiled: bool) -> None:
        self.all_steps += steps
        self.all_seconds += seconds
        if not compiled:
            self.steady_steps += steps
            self.steady_seconds += seconds

    @property
    def steps_per_second(self) -> float:
        if self.steady_seconds > 0:
            return self.steady_steps / self.steady_seconds
        return self.all_steps / self.all_seconds if self.all_seconds > 0 else 0.0


def train_to_completion(config: RunConfig, ctx: JobContext) -> TrainState:
    """Train from the checkpoint in `ctx.checkpoint_dir` (or from `seed_key(config.seed)`)
    to the whole budget; returns the final TrainState, saved at `checkpoint_path`.

    Raises JobStopped (after saving) when `ctx.should_stop()` turns true after a chunk, and
    lets TrainingDivergedError (nothing of the bad chunk kept) and LeaseLost propagate.
    """
    cached = _cached_trainer(_program_config(config))
    trainer = cached.trainer
    path = checkpoint_path(ctx.checkpoint_dir)
    if path.exists():
        state = load_checkpoint(path, trainer.state_template())
    else:
        state = trainer.init(seed_key(config.seed))
    total_iterations = trainer.num_iterations
    total_steps = total_iterations * trainer.steps_per_iteration
    chunk = chunk_iterations(config)
    throughput = Throughput()
    last_save = time.monotonic()
    iteration = int(state.iteration)
    while iteration < total_iterations:
        size = min(chunk, total_iterations - iteration)
        started = time.monotonic()
        state, metrics = trainer.run_chunk(state, size)
        throughput.add(
            size * trainer.steps_per_iteration,
            time.monotonic() - started,
            size not in cached.sizes_run,
        )
        cached.sizes_run.add(size)
        iteration = int(state.iteration)
        rows = trainer.curve_rows(metrics)
        if rows:
            ctx.write_curves(rows)
        stop = ctx.should_stop()
        finished = iteration >= total_iterations
        if stop or finished or time.monotonic() - last_save >= CHECKPOINT_EVERY_S:
            save_checkpoint(path, state)
            last_save = time.monotonic()
        ctx.heartbeat()
        ctx.report_progress(trainer.env_steps(state), total_steps, throughput.steps_per_second)
        if stop:
            raise JobStopped(f"stopped at iteration {iteration} of {total_iterations}")
    return state


def execute_run(config: RunConfig, ctx: JobContext) -> None:
    """Train (resuming from `ctx.checkpoint_dir`), evaluate, and record everything via ctx.

    Returns only when the run is complete: every (scenario, round) of `config.eval` written,
    the final checkpoint and one trajectory per scenario recorded as artifacts. A resumed
    attempt whose training had finished goes straight to the evaluation (writes are
    idempotent, so evaluating again is harmless).
    """
    state = train_to_completion(config, ctx)
    if ctx.should_stop():
        raise JobStopped("stopped before the evaluation (training complete and saved)")
    trainer = _cached_trainer(_program_config(config)).trainer
    result = evaluate_policy(config, trainer.policy_params(state), trainer.policy_apply)
    ctx.write_artifact("checkpoint", checkpoint_path(ctx.checkpoint_dir))
    for scenario, trajectory in result.trajectories.items():
        written = save_trajectory(trajectory_path(ctx.checkpoint_dir, scenario), trajectory)
        ctx.write_artifact("trajectory", written)
    ctx.write_evaluations(result.rows)
    ctx.heartbeat()
