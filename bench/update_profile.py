"""Where an iteration's update spends its time (issue 31, "A faster update").

For each algorithm and env count the real Trainer is built and one real rollout (24 steps of
the pursuit env under the freshly initialised policy) gives a real Batch `[T, B, A, ...]`;
then each piece below is jitted on its own and timed (block_until_ready, warm-up excluded,
median of `--repeats`; a piece shorter than 10 ms is called several times per repeat, its
calls queued back to back, so dispatch latency does not count):

* iteration: one whole iteration (rollout + build_batch + update + statistics);
* rollout: `collect_rollout`; build_batch: the critics on s and s', GAE, targets;
* update: `algorithm.update` (K epochs x M minibatches), at the default float32 matmul
  precision and again under `jax.default_matmul_precision("highest")`;
* inside the update: shuffle_epoch (flatten + advantage normalisation + one epoch's
  permutation and gather of the M minibatches), actor_forward (the policy on a minibatch),
  actor_grad (the actor loss's value_and_grad), critic_step (every critic's loss,
  value_and_grad and Adam step), actor_optax (the actor's clip + Adam update and apply),
  critic_optax (the same for the critics), and, where the TASRP variant uses them, teacher
  (`teacher_residual`) and risk (`explicit_risk`) on a minibatch's raw observations.

minibatch_steps_ms = E * (shuffle_epoch + M * (actor_grad + actor_optax + critic_step)) is
what the update would cost if its pieces ran back to back; update_gflop_pieces sums XLA's
cost analysis of those pieces the same way (the whole update's own analysis, update_gflop_xla,
counts each loop body once). update_tflops = update_gflop_pieces / update time.

With `--runs K`, K independent runs (keys 0..K-1: own env states, learners and batches) are
vmapped over every piece, as a run batch of issue 31 would be.

    python -m bench.update_profile --algorithms tasrp,mappo --envs 1024,4096,16384
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple
from unittest import mock

import jax
import jax.numpy as jnp
import optax

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.common import peak_memory_mib, provenance
from tasrp.algos import observation_geometry as obs_geo
from tasrp.algos import ppo
from tasrp.algos.base import Algorithm, Batch, LearnerState
from tasrp.algos.critics import Critics
from tasrp.algos.rollout import build_batch, collect_rollout
from tasrp.config import (
    ABLATION_FLAGS,
    ALGORITHM_NAMES,
    COMPUTE_DTYPES,
    TrainConfig,
    make_run_config,
)
from tasrp.training.train import Trainer, TrainState, seed_key

MIN_REPEAT_S = 0.01  # a repeat of a faster piece queues several calls
MAX_CALLS_PER_REPEAT = 200


class UpdateParts(NamedTuple):
    """What an algorithm's update hands to `ppo.ppo_update`: its loss, critics, optimisers."""

    train: TrainConfig
    critics: Critics
    actor_loss: ppo.ActorLossFn
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation


def update_parts(algorithm: Algorithm, learner: LearnerState, batch: Batch) -> UpdateParts | None:
    """The pieces of `algorithm.update` when it runs `ppo.ppo_update` (MAPPO, the TASRP
    family), else None. They are closures of the algorithm's builder, so they are read from
    the builder's own call (traced abstractly once), not rebuilt here: the pieces timed are
    exactly those the update runs."""
    module = sys.modules[algorithm.update.__module__]
    if getattr(module, "ppo_update", None) is not ppo.ppo_update:
        return None
    captured: dict[str, Any] = {}

    def capture(learner, batch, key, **parts):
        captured.update(parts)
        return learner, {}

    with mock.patch.object(module, "ppo_update", capture):
        # A fresh function: a trace of algorithm.update cached by jit would skip the capture.
        jax.eval_shape(lambda *args: algorithm.update(*args), learner, batch, seed_key(0))
    return UpdateParts(**captured)


def flops_of(compiled: Any) -> float | None:
    """XLA's flop count of a compiled program, where the backend reports one."""
    try:
        analysis = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 (not every backend implements it)
        return None
    if isinstance(analysis, list | tuple):
        analysis = analysis[0] if analysis else {}
    flops = (analysis or {}).get("flops")
    return None if flops is None or flops < 0 else float(flops)


class Timed(NamedTuple):
    """A piece's median time (s), its compile time (s) and XLA's flop count."""

    seconds: float
    compile_s: float
    flops: float | None


class Pieces:
    """Programs lowered one by one (tracing is Python), compiled side by side on a thread
    pool (XLA releases the GIL), then each timed on its own."""

    def __init__(self, repeats: int, threads: int) -> None:
        self.repeats, self.threads = repeats, threads
        self.lowered: dict[str, Any] = {}
        self.compiled: dict[str, Any] = {}
        self.compile_s: dict[str, float] = {}

    def add(self, name: str, fn: Callable, args: tuple, precision: str | None = None) -> None:
        """Lower `jax.jit(fn)` for `args` (arrays or ShapeDtypeStructs), under `precision`."""
        scope = jax.default_matmul_precision(precision) if precision else contextlib.nullcontext()
        with scope:
            self.lowered[name] = jax.jit(fn).lower(*args)

    def compile_all(self) -> float:
        """Compile every lowered program; returns the wall time of all of them."""

        def compile_one(name: str) -> tuple[str, Any, float]:
            start = time.perf_counter()
            compiled = self.lowered[name].compile()
            return name, compiled, time.perf_counter() - start

        start = time.perf_counter()
        pending = [name for name in self.lowered if name not in self.compiled]
        with ThreadPoolExecutor(self.threads) as pool:
            for name, compiled, seconds in pool.map(compile_one, pending):
                self.compiled[name], self.compile_s[name] = compiled, seconds
        return time.perf_counter() - start

    def run(self, name: str, *args: Any) -> Any:
        return self.compiled[name](*args)

    def time(self, name: str, *args: Any) -> Timed:
        """Median seconds of one call (warm-up excluded; a piece under MIN_REPEAT_S is
        called several times per repeat, queued, so dispatch latency hides behind it)."""
        compiled = self.compiled[name]
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        first = time.perf_counter() - start
        calls = max(1, min(MAX_CALLS_PER_REPEAT, int(MIN_REPEAT_S / max(first, 1e-9))))
        times = []
        for _ in range(self.repeats):
            start = time.perf_counter()
            for _ in range(calls):
                out = compiled(*args)
            jax.block_until_ready(out)
            times.append((time.perf_counter() - start) / calls)
        return Timed(statistics.median(times), self.compile_s[name], flops_of(compiled))


def optax_step(tx: optax.GradientTransformation) -> Callable:
    """(params, opt_state, grads) -> (params, opt_state): one update and apply of `tx`."""

    def step(params: Any, opt_state: Any, grads: Any) -> tuple[Any, Any]:
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    return step


def measure(
    algorithm_name: str,
    num_envs: int,
    runs: int,
    repeats: int,
    iteration: bool,
    threads: int,
    compute_dtype: str = "float32",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """One row (milliseconds, flops) and its compile times for an algorithm at `num_envs`,
    its networks computed in `compute_dtype` (train.compute_dtype)."""
    config = make_run_config(
        algorithm_name, train={"num_envs": num_envs, "compute_dtype": compute_dtype}
    )
    train = config.train
    trainer = Trainer(config)
    program, algorithm = trainer.program, trainer.algorithm
    batched = runs > 1

    def lift(fn: Callable) -> Callable:
        """`fn` over K stacked runs (vmapped) or over one run as the trainer runs it."""
        return jax.vmap(fn) if batched else fn

    if batched:
        state: TrainState = trainer.init_batch(
            [config] * runs, jnp.stack([seed_key(s) for s in range(runs)])
        )
    else:
        state = trainer.init(seed_key(0))
    keys = jax.vmap(jax.random.split)(state.key) if batched else jax.random.split(state.key)
    rollout_key, update_key = (keys[:, 0], keys[:, 1]) if batched else (keys[0], keys[1])
    learner = state.learner

    def rollout(learner, normalizers, env_state, key):
        return collect_rollout(
            program.batched_env,
            algorithm,
            learner.actor_params,
            normalizers.obs,
            env_state,
            key,
            train.rollout_length,
        )[1]

    def make_batch(learner, normalizers, transitions):
        return build_batch(algorithm, learner.critic_params, normalizers, transitions, train)[0]

    # Shapes first, so that every program can be lowered before anything runs.
    rollout_args = (learner, state.normalizers, state.env_state, rollout_key)
    transitions_shape = jax.eval_shape(lift(rollout), *rollout_args)
    batch_shape = jax.eval_shape(lift(make_batch), learner, state.normalizers, transitions_shape)
    if batched:  # the capture traces one run's update
        first_run = partial(jax.tree_util.tree_map, lambda x: x[0])
        parts = update_parts(algorithm, first_run(learner), jax.eval_shape(first_run, batch_shape))
    else:
        parts = update_parts(algorithm, learner, batch_shape)

    pieces = Pieces(repeats, threads)
    if iteration:
        pieces.add("iteration", lift(program.iteration), (state,))
    pieces.add("rollout", lift(rollout), rollout_args)
    pieces.add("build_batch", lift(make_batch), (learner, state.normalizers, transitions_shape))
    update_args = (learner, batch_shape, update_key)
    pieces.add("update", lift(algorithm.update), update_args)
    pieces.add("update_highest", lift(algorithm.update), update_args, "highest")
    if parts is not None:
        count = parts.train.num_minibatches
        first = lift(lambda b, k: ppo.first_minibatch(b, k, count))
        minibatch_shape = jax.eval_shape(first, batch_shape, update_key)

        def shuffle_epoch(batch, key):
            flat = ppo.normalize_advantages(ppo.flatten_batch(batch))
            return ppo.shuffled_minibatches(flat, key, count)

        def actor_forward(learner, minibatch):
            return algorithm.policy(learner.actor_params, minibatch.obs_norm, minibatch.obs)

        def actor_grad(learner, minibatch):
            return jax.value_and_grad(parts.actor_loss, has_aux=True)(
                learner.actor_params, minibatch, learner.lagrange
            )

        def critic_grads(learner, minibatch):
            targets = {"reward": minibatch.reward_target, "cost": minibatch.cost_target}
            return jax.grad(parts.critics.loss, has_aux=True)(
                learner.critic_params, minibatch.critic_input, targets, parts.train.value_coef
            )[0]

        def critic_step(learner, minibatch):
            return ppo.critic_step(
                learner.critic_params,
                learner.critic_opt_state,
                minibatch,
                parts.critics,
                parts.critic_tx,
                parts.train.value_coef,
            )

        actor_grads_shape = jax.eval_shape(lift(actor_grad), learner, minibatch_shape)[1]
        critic_grads_shape = jax.eval_shape(lift(critic_grads), learner, minibatch_shape)
        pieces.add("minibatch", first, (batch_shape, update_key))  # an input, not timed
        pieces.add("critic_grads", lift(critic_grads), (learner, minibatch_shape))  # ditto
        pieces.add("shuffle_epoch", lift(shuffle_epoch), (batch_shape, update_key))
        pieces.add("actor_forward", lift(actor_forward), (learner, minibatch_shape))
        pieces.add("actor_grad", lift(actor_grad), (learner, minibatch_shape))
        pieces.add("critic_step", lift(critic_step), (learner, minibatch_shape))
        actor_optax_args = (learner.actor_params, learner.actor_opt_state, actor_grads_shape)
        pieces.add("actor_optax", lift(optax_step(parts.actor_tx)), actor_optax_args)
        critic_optax_args = (learner.critic_params, learner.critic_opt_state, critic_grads_shape)
        pieces.add("critic_optax", lift(optax_step(parts.critic_tx)), critic_optax_args)
        env, cfg = config.env, config.tasrp
        tasrp_family = algorithm_name in ABLATION_FLAGS
        obs_shape = minibatch_shape.obs
        if tasrp_family and cfg.use_teacher:
            teacher = lift(lambda o: obs_geo.teacher_residual(o, env, cfg))
            pieces.add("teacher", teacher, (obs_shape,))
        if tasrp_family and cfg.use_residual and cfg.use_explicit_risk:
            pieces.add("risk", lift(lambda o: obs_geo.explicit_risk(o, env, cfg)), (obs_shape,))
    compile_wall_s = pieces.compile_all()

    timed: dict[str, Timed] = {}
    if iteration:
        timed["iteration"] = pieces.time("iteration", state)
    timed["rollout"] = pieces.time("rollout", *rollout_args)
    transitions = pieces.run("rollout", *rollout_args)
    timed["build_batch"] = pieces.time("build_batch", learner, state.normalizers, transitions)
    batch = pieces.run("build_batch", learner, state.normalizers, transitions)
    timed["update"] = pieces.time("update", learner, batch, update_key)
    timed["update_highest"] = pieces.time("update_highest", learner, batch, update_key)
    if parts is not None:
        minibatch = pieces.run("minibatch", batch, update_key)
        actor_grads = pieces.run("actor_grad", learner, minibatch)[1]
        critic_grad_tree = pieces.run("critic_grads", learner, minibatch)
        timed["shuffle_epoch"] = pieces.time("shuffle_epoch", batch, update_key)
        for name in ("actor_forward", "actor_grad", "critic_step"):
            timed[name] = pieces.time(name, learner, minibatch)
        timed["actor_optax"] = pieces.time(
            "actor_optax", learner.actor_params, learner.actor_opt_state, actor_grads
        )
        timed["critic_optax"] = pieces.time(
            "critic_optax", learner.critic_params, learner.critic_opt_state, critic_grad_tree
        )
        for name in ("teacher", "risk"):
            if name in pieces.compiled:
                timed[name] = pieces.time(name, minibatch.obs)

    row = row_of(algorithm_name, num_envs, runs, train, timed, parts is not None)
    compiles = {"algorithm": algorithm_name, "num_envs": num_envs, "runs": runs}
    compiles |= {name: round(seconds, 2) for name, seconds in pieces.compile_s.items()}
    compiles["wall"] = round(compile_wall_s, 2)
    return row, compiles


PIECES = (
    "iteration",
    "rollout",
    "build_batch",
    "update",
    "update_highest",
    "shuffle_epoch",
    "actor_forward",
    "actor_grad",
    "critic_step",
    "actor_optax",
    "critic_optax",
    "teacher",
    "risk",
)


def row_of(
    algorithm: str, num_envs: int, runs: int, train: TrainConfig, timed: dict, has_parts: bool
) -> dict[str, Any]:
    """The table row: every piece's ms (None where not measured), flops and rates."""

    def ms(name: str) -> float | None:
        return 1e3 * timed[name].seconds if name in timed else None

    row: dict[str, Any] = {
        "algorithm": algorithm,
        "num_envs": num_envs,
        "runs": runs,
        "transitions": runs * num_envs * train.rollout_length,
    }
    row |= {f"{name}_ms": ms(name) for name in PIECES}
    epochs, count = train.update_epochs, train.num_minibatches
    step = ("actor_grad", "actor_optax", "critic_step")
    if has_parts:
        row["minibatch_steps_ms"] = epochs * (
            ms("shuffle_epoch") + count * sum(ms(name) for name in step)
        )
        piece_flops = [timed[name].flops for name in ("shuffle_epoch", *step)]
        flops = (
            None
            if None in piece_flops
            else epochs * (piece_flops[0] + count * sum(piece_flops[1:]))
        )
    else:
        row["minibatch_steps_ms"], flops = None, None
    xla_flops = timed["update"].flops
    row["update_gflop_xla"] = None if xla_flops is None else xla_flops / 1e9
    row["update_gflop_pieces"] = None if flops is None else flops / 1e9
    seconds = timed["update"].seconds
    row["update_tflops"] = None if flops is None else flops / seconds / 1e12
    row["update_tflops_highest"] = (
        None if flops is None else flops / timed["update_highest"].seconds / 1e12
    )
    row["peak_gpu_mib"] = peak_memory_mib()
    return row


def print_table(row: dict[str, Any]) -> None:
    """The row as a readable table: each piece's ms, share of the update, and flop rate."""
    update_ms = row["update_ms"]
    print(
        f"\n{row['algorithm']}  num_envs={row['num_envs']}  runs={row['runs']}  "
        f"transitions={row['transitions']:,}"
    )
    print(f"  {'piece':<16}{'ms':>12}{'x update':>10}")
    for name in PIECES:
        value = row[f"{name}_ms"]
        if value is not None:
            print(f"  {name:<16}{value:>12.4f}{value / update_ms:>10.3f}")
    if row["minibatch_steps_ms"] is not None:
        print(f"  {'pieces summed':<16}{row['minibatch_steps_ms']:>12.4f}", end="")
        print(f"{row['minibatch_steps_ms'] / update_ms:>10.3f}")
    for key in ("update_gflop_xla", "update_gflop_pieces"):
        if row[key] is not None:
            print(f"  {key:<22}{row[key]:>12.3f} GFLOP")
    if row["update_tflops"] is not None:
        print(
            f"  achieved {row['update_tflops']:.3f} TFLOP/s (default precision), "
            f"{row['update_tflops_highest']:.3f} (highest)"
        )
    sys.stdout.flush()


def int_list(text: str) -> list[int]:
    return [int(part) for part in text.split(",") if part]


def name_list(text: str) -> list[str]:
    names = [part for part in text.split(",") if part]
    for name in names:
        if name not in ALGORITHM_NAMES:
            raise argparse.ArgumentTypeError(f"{name!r} is not one of {list(ALGORITHM_NAMES)}")
    return names


def default_out() -> Path:
    return Path(os.environ.get("OUT", "bench/results")) / "update_profile.json"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", type=name_list, default=["tasrp", "mappo"])
    parser.add_argument("--envs", type=int_list, default=[1024, 4096, 16384])
    parser.add_argument("--runs", type=int, default=1, help="K runs vmapped over every piece")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--no-iteration",
        dest="iteration",
        action="store_false",
        help="skip the whole iteration (its compile is the largest)",
    )
    parser.add_argument(
        "--compile-threads",
        type=int,
        default=min(8, os.cpu_count() or 1),
        help="programs of one row compiled side by side",
    )
    parser.add_argument(
        "--compute-dtype", choices=COMPUTE_DTYPES, default="float32", help="train.compute_dtype"
    )
    parser.add_argument("--out", type=Path, default=None, help="JSON path (stem: doc section)")
    args = parser.parse_args(argv)
    if min(args.runs, args.repeats, args.compile_threads) < 1:
        parser.error("--runs, --repeats and --compile-threads must be >= 1")
    out = args.out or default_out()
    header = {
        "benchmark": "update_profile",
        **provenance(),
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
        "compute_dtype": args.compute_dtype,
        "timing": f"median of {args.repeats}",
        "batch": "one real rollout of the initial policy",
    }
    rows, compiles = [], []
    for num_envs in args.envs:  # ascending sizes keep peak_gpu_mib the latest size's
        for name in args.algorithms:
            row, compile_s = measure(
                name,
                num_envs,
                args.runs,
                args.repeats,
                args.iteration,
                args.compile_threads,
                args.compute_dtype,
            )
            rows.append(row)
            compiles.append(compile_s)
            print_table(row)
            # Written after every row, so a time limit that cuts a later one keeps the earlier.
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps({**header, "rows": rows, "compile_s": compiles}, indent=2))
    print(out, flush=True)


if __name__ == "__main__":
    main()
