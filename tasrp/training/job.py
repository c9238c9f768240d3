"""Runs as a worker executes them: `execute_batch(configs, contexts)` trains 1..N runs with
equal `tasrp.config.batch_key` as one vmapped program (a single run is a batch of one),
each member through its own context (the contract of tasrp.contract).

    train in chunks -> after each: curves, checkpoint (atomic), heartbeat, progress, stop?
    -> the final checkpoint and the policy as artifacts -> evaluate (tasrp.training.evaluate)
    one scenario at a time -> after each: its trajectory (an artifact), its evaluation rows

The members differ only in the fields the program takes as traced values (seed, noise
stds, TASRP's ablation switches: docs/training.md "Run batches"); their states are stacked
and advance with `Trainer.run_chunk_batch`. Each member keeps its own checkpoint, curves,
progress, evaluation and outcome.

Files in `ctx.checkpoint_dir` (`tasrp.training.checkpoint` format): `latest.msgpack` (the
member's TrainState without its env state, `checkpoint_parts`: what resumes it),
`envs.msgpack` (its env state while it trains: with it a resumed run continues exactly as an
uninterrupted one; without it, or at another iteration, the envs are reset: `Trainer.resume`;
removed once training is complete), `policy.msgpack` (its final evaluation policy,
`tasrp.training.train.save_policy`: what `tasrp evaluate` re-evaluates) and
`trajectory-<scenario>.npz` (`tasrp.trajectory.save_trajectory`).
Everything reaches the database only through `ctx`; the worker records wall time and
outcome itself. See docs/evaluation.md ("The job") and docs/platform.md ("Run batches").
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tasrp.config import RunConfig, batch_config, batch_key
from tasrp.contract import (
    CHECKPOINT_ARTIFACT,
    POLICY_ARTIFACT,
    TRAJECTORY_ARTIFACT,
    JobContext,
    JobStopped,
    LeaseLost,
)
from tasrp.training.evaluate import (
    EvaluationKey,
    EvaluationResult,
    evaluate_scenarios,
    evaluation_key,
)
from tasrp.training.train import (
    CheckpointError,
    PolicyParams,
    Trainer,
    TrainingDivergedError,
    TrainState,
    checkpoint_parts,
    load_checkpoint,
    save_checkpoint,
    save_policy,
)
from tasrp.trajectory import save_trajectory

# Called as `on_outcome(index, outcome)` once a member's outcome is final (None: complete).
OnOutcome = Callable[[int, "BaseException | None"], None]

CHECKPOINT_NAME = "latest.msgpack"
ENVS_NAME = "envs.msgpack"
POLICY_NAME = "policy.msgpack"
# Saving after every chunk would spend much of a run on disk writes (a TrainState is
# megabytes, a chunk about a second: docs/BENCHMARKS.md "Measurements cited by code
# comments"); a chunk is saved when this much time has passed since the last save, before
# stopping, and at the end of training. A crash loses at most this much training.
CHECKPOINT_EVERY_S = 60.0


def checkpoint_path(checkpoint_dir: Path) -> Path:
    return Path(checkpoint_dir) / CHECKPOINT_NAME


def envs_path(checkpoint_dir: Path) -> Path:
    return Path(checkpoint_dir) / ENVS_NAME


def save_member(checkpoint_dir: Path, state: TrainState, with_envs: bool = True) -> None:
    """Checkpoint one member's state: its env part (`envs.msgpack`, or none when
    `with_envs` is false: training is complete), then the rest (`latest.msgpack`). Each
    file is written atomically; the env part is used only at the iteration of the rest, so
    a crash between the two writes leaves a resumable checkpoint."""
    kept, envs = checkpoint_parts(state)
    if with_envs:
        save_checkpoint(envs_path(checkpoint_dir), envs)
    else:
        envs_path(checkpoint_dir).unlink(missing_ok=True)
    save_checkpoint(checkpoint_path(checkpoint_dir), kept)


def policy_path(checkpoint_dir: Path) -> Path:
    return Path(checkpoint_dir) / POLICY_NAME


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
    # (chunk size, batch size) pairs whose program is already compiled
    sizes_run: set[tuple[int, int]] = field(default_factory=set)


@functools.lru_cache(maxsize=1)
def _cached_trainer(batch: RunConfig) -> _CachedTrainer:
    """One Trainer per worker process and batch program (`batch_config`): runs of one batch
    key reuse its compiled chunks, whichever members they train with."""
    return _CachedTrainer(Trainer(batch))


def batch_trainer(config: RunConfig) -> Trainer:
    """The worker process's Trainer of `config`'s batch program (`batch_config(config)`)."""
    return _cached_trainer(batch_config(config)).trainer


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


def _iteration(state: TrainState) -> int:
    """Completed iterations of a state (of its first member if it is a batch)."""
    return int(np.asarray(state.iteration).reshape(-1)[0])


def _member(config: RunConfig) -> str:
    """A member as messages name it."""
    return f"{config.algorithm} {config.noise} seed {config.seed}"


def _load_or_init(trainer: Trainer, config: RunConfig, ctx: JobContext) -> TrainState:
    """The member's checkpoint (`save_member`; with fresh envs when its env part is
    missing, unreadable or of another iteration: `Trainer.resume`), else its initial state
    (that of a batch of one, so a member starts alike in every batch)."""
    path = checkpoint_path(ctx.checkpoint_dir)
    if not path.exists():
        [state] = Trainer.member_states(trainer.init_batch([config]))
        return state
    kept_template, envs_template = trainer.checkpoint_templates()
    kept = load_checkpoint(path, kept_template)
    envs = None
    if envs_path(ctx.checkpoint_dir).exists():
        try:
            envs = load_checkpoint(envs_path(ctx.checkpoint_dir), envs_template, "the env state")
        except (CheckpointError, OSError):
            envs = None  # only the resume's exactness depends on it
    return trainer.resume(kept, envs)


def _train_batch(
    configs: Sequence[RunConfig],
    contexts: Sequence[JobContext],
    on_outcome: OnOutcome | None = None,
) -> list[TrainState | BaseException]:
    """Train a run batch, each member from the checkpoint in its `ctx.checkpoint_dir` (or
    from its initial state, root key `seed_key(config.seed)`), to the whole budget.

    Returns per member its final TrainState (saved at its `checkpoint_path`) or the
    exception that ended its training:

    - JobStopped: its checkpoint stood at another iteration than the lead's (the first
      member that loaded): left untouched, not trained; or some member's `should_stop()`
      turned true after a chunk (every checkpoint saved first); or another member diverged
      or lost its lease (this member's last good state saved first);
    - TrainingDivergedError: it diverged itself (nothing of the bad chunk kept);
    - LeaseLost: raised by its own context;
    - what loading its checkpoint raised (e.g. CheckpointError).

    Members that do not train (a checkpoint at another iteration, or one that did not load)
    are passed to `on_outcome(index, outcome)` before the training starts, so that the
    worker gives them back at once instead of holding them while the others train.

    Raises ValueError when the members' batch keys differ; any other exception of the
    loop (e.g. a database error in a write) propagates: it concerns the whole batch.
    """
    if not configs or len(configs) != len(contexts):
        raise ValueError(f"{len(configs)} configs for {len(contexts)} contexts")
    key = batch_key(configs[0])
    if any(batch_key(config) != key for config in configs):
        raise ValueError("the runs of a batch must have equal batch keys (tasrp.config.batch_key)")
    cached = _cached_trainer(batch_config(configs[0]))
    results: list[TrainState | BaseException | None] = [None] * len(configs)
    states: dict[int, TrainState] = {}
    for index, (config, ctx) in enumerate(zip(configs, contexts, strict=True)):
        try:
            states[index] = _load_or_init(cached.trainer, config, ctx)
        except Exception as err:  # this member's checkpoint: its problem alone
            results[index] = err
    members: list[int] = []
    if states:
        lead = _iteration(next(iter(states.values())))
        for index, state in states.items():
            at = _iteration(state)
            if at == lead:
                members.append(index)
            else:
                results[index] = JobStopped(
                    f"checkpoint at iteration {at}, its batch's lead at {lead}: "
                    "released untouched"
                )
    if on_outcome is not None:
        for index, result in enumerate(results):
            if result is not None:
                on_outcome(index, result)
    if members:
        trained = _train_members(
            cached,
            [configs[i] for i in members],
            [contexts[i] for i in members],
            [states[i] for i in members],
        )
        for index, outcome in zip(members, trained, strict=True):
            results[index] = outcome
    done = [result for result in results if result is not None]
    assert len(done) == len(results), "every member has a state or an outcome"
    return done


def _train_members(
    cached: _CachedTrainer,
    configs: list[RunConfig],
    contexts: list[JobContext],
    states: list[TrainState],
) -> list[TrainState | BaseException]:
    """The chunk loop of `_train_batch` over members at one iteration, stacked into one
    vmapped program (`Trainer.run_chunk_batch`; a single run is a batch of one)."""
    trainer = cached.trainer
    count = len(states)
    everyone = range(count)
    batch = Trainer.stack_members(states)

    def save(state: TrainState, which: list[int]) -> None:
        parts = Trainer.member_states(state)
        complete = _iteration(state) >= trainer.num_iterations
        for j in which:
            save_member(contexts[j].checkpoint_dir, parts[j], with_envs=not complete)

    steps = trainer.steps_per_iteration
    total_iterations = trainer.num_iterations
    total_steps = total_iterations * steps
    chunk = chunk_iterations(configs[0])
    throughput = Throughput()  # per member: each did every step of every chunk
    last_save = time.monotonic()
    iteration = _iteration(batch)
    lost: dict[int, LeaseLost] = {}
    while iteration < total_iterations:
        size = min(chunk, total_iterations - iteration)
        started = time.monotonic()
        try:
            new_batch, metrics = trainer.run_chunk_batch(batch, size)
        except TrainingDivergedError as err:
            bad = err.seed_index or 0
            others = [j for j in everyone if j != bad]
            save(batch, others)  # their last good states: they resume from there
            released = JobStopped(
                f"released: {_member(configs[bad])} of its batch diverged at "
                f"iteration {err.iteration}"
            )
            return [err if j == bad else released for j in everyone]
        batch = new_batch
        compiled = (size, count) not in cached.sizes_run
        throughput.add(size * steps, time.monotonic() - started, compiled)
        cached.sizes_run.add((size, count))
        iteration = _iteration(batch)
        lost = {}
        for j, ctx in enumerate(contexts):
            rows = trainer.curve_rows(trainer.member_metrics(metrics, j, configs[j]))
            if rows:
                try:
                    ctx.write_curves(rows)
                except LeaseLost as err:
                    lost[j] = err
        stop = any([ctx.should_stop() for j, ctx in enumerate(contexts) if j not in lost])
        finished = iteration >= total_iterations
        due = time.monotonic() - last_save >= CHECKPOINT_EVERY_S
        saved = stop or finished or bool(lost) or due
        if saved:
            save(batch, [j for j in everyone if j not in lost])
            last_save = time.monotonic()
        for j, ctx in enumerate(contexts):
            if j not in lost:
                try:
                    ctx.heartbeat()
                    ctx.report_progress(iteration * steps, total_steps, throughput.steps_per_second)
                except LeaseLost as err:
                    lost[j] = err
        if lost and not saved:
            save(batch, [j for j in everyone if j not in lost])
        if stop or (lost and not finished):
            names = [_member(configs[j]) for j in sorted(lost)]
            why = "" if stop else f" ({', '.join(names)} of its batch lost the lease)"
            stopped = JobStopped(f"stopped at iteration {iteration} of {total_iterations}{why}")
            return [lost.get(j, stopped) for j in everyone]
    final = Trainer.member_states(batch)
    return [lost.get(j, final[j]) for j in everyone]  # lost on the last chunk: the others go on


def _evaluate_members(
    configs: Sequence[RunConfig], contexts: Sequence[JobContext], states: Sequence[TrainState]
) -> list[BaseException | None]:
    """Evaluate trained members of one run batch and one evaluation protocol together
    (`tasrp.training.evaluate.evaluate_scenarios`, one vmapped program per scenario, each
    member with its own policy, switches and observation noise) and record each via its
    ctx: first the final checkpoint
    and the policy file as artifacts, then, as soon as a scenario is evaluated and before
    the next one runs, that scenario's trajectory (an artifact) and its rounds of
    `config.eval` (so `tasrp status` shows which scenario is being evaluated).

    Returns per member None (recorded) or the exception that ended it: JobStopped for all
    if any `ctx.should_stop()` before the evaluation (training is complete and saved), a
    recording error for that member alone (its later scenarios are not recorded; once no
    member is left the evaluation stops), an evaluation error for the members still left.
    """
    if any(ctx.should_stop() for ctx in contexts):
        stopped = JobStopped("stopped before the evaluation (training complete and saved)")
        return [stopped for _ in contexts]
    trainer = batch_trainer(configs[0])
    policies = [trainer.member_policy(s) for s in states]
    outcomes: list[BaseException | None] = [None] * len(contexts)

    def record(index: int, write: Callable[[], None]) -> None:
        try:
            write()
        except Exception as err:
            outcomes[index] = err

    def nobody_left() -> bool:
        return all(outcome is not None for outcome in outcomes)

    for index, (ctx, policy) in enumerate(zip(contexts, policies, strict=True)):
        record(index, functools.partial(_record_policy, ctx, policy.params))
    scenarios = evaluate_scenarios(configs, policies, trainer.member_policy_apply)
    try:
        # Each next() evaluates one scenario: nothing is evaluated for nobody.
        while not nobody_left() and (per_member := next(scenarios, None)) is not None:
            for index, (ctx, result) in enumerate(zip(contexts, per_member, strict=True)):
                if outcomes[index] is None:
                    record(index, functools.partial(_record_scenario, ctx, result))
    except Exception as err:
        return [err if outcome is None else outcome for outcome in outcomes]
    return outcomes


def _record_policy(ctx: JobContext, policy: PolicyParams) -> None:
    """A trained member's final checkpoint and policy file, as artifacts."""
    ctx.write_artifact(CHECKPOINT_ARTIFACT, checkpoint_path(ctx.checkpoint_dir))
    ctx.write_artifact(POLICY_ARTIFACT, save_policy(policy_path(ctx.checkpoint_dir), policy))


def _record_scenario(ctx: JobContext, result: EvaluationResult) -> None:
    """One evaluated scenario of a member: its trajectory (an artifact), then its rounds."""
    for scenario, trajectory in result.trajectories.items():
        written = save_trajectory(trajectory_path(ctx.checkpoint_dir, scenario), trajectory)
        ctx.write_artifact(TRAJECTORY_ARTIFACT, written)
    ctx.write_evaluations(result.rows)
    ctx.heartbeat()


def execute_batch(
    configs: Sequence[RunConfig],
    contexts: Sequence[JobContext],
    on_outcome: OnOutcome | None = None,
) -> list[BaseException | None]:
    """Train, evaluate and record a run batch: 1..N runs with equal `batch_key` (a single
    run is a batch of one), member i through `contexts[i]`.

    Training is one vmapped program (`_train_batch`), resuming each member from its
    `ctx.checkpoint_dir`. The members that finished training are then evaluated, those of
    one evaluation protocol together (`_evaluate_members`), each with its own policy,
    switches and observation noise. A resumed attempt whose training had finished
    goes straight to the evaluation (writes are idempotent, so evaluating again is
    harmless).

    Returns per member None when the run is complete (every (scenario, round) of its
    `config.eval` written, each scenario's as soon as it is evaluated; the final
    checkpoint, the policy and one trajectory per scenario recorded as artifacts), else the
    exception that ended it: JobStopped (give it back untouched: its checkpoint is saved),
    TrainingDivergedError or LeaseLost for the member concerned (the others then get
    JobStopped), an evaluation error for the members evaluated with it (but a member whose
    recording failed first gets that error), and any other training error (a ValueError
    for members of different batch keys) for every member still in training.
    `on_outcome(index, outcome)` is called once per member as soon as its outcome is final:
    members left out of the training before it starts, the members that did not finish
    training when training ends, each evaluated member after its evaluation.
    """
    reported: dict[int, BaseException | None] = {}

    def report(index: int, outcome: BaseException | None) -> None:
        reported[index] = outcome
        if on_outcome is not None:
            on_outcome(index, outcome)

    try:
        trained = _train_batch(configs, contexts, report)
    except Exception as err:
        for index in range(len(configs)):
            if index not in reported:
                report(index, err)
        return [reported[index] for index in range(len(configs))]
    together: dict[EvaluationKey, list[int]] = {}
    for index, result in enumerate(trained):
        if index in reported:
            continue
        if isinstance(result, BaseException):
            report(index, result)
        else:
            together.setdefault(evaluation_key(configs[index]), []).append(index)
    for members in together.values():
        outcomes = _evaluate_members(
            [configs[i] for i in members], [contexts[i] for i in members],
            [trained[i] for i in members],
        )
        for index, outcome in zip(members, outcomes, strict=True):
            report(index, outcome)
    return [reported[index] for index in range(len(configs))]
