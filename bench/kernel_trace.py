"""Where the device's time goes in a run batch's chunk (issue 31, "A faster update").

For each ALGORITHM:SIZE of `--family` (the paper grids' members, as `bench.batch_throughput`
takes them) the worker's own chunk program (`Trainer.chunk_function(chunk, batched=True)`) is
compiled with its rollout, build_batch and update under named scopes (in this process only:
a scope is metadata, the arithmetic is the worker's), run once untimed, once timed without
the profiler (untraced_wall_ms: the profiler's own cost per kernel stays out of it), then
once under `jax.profiler`. Each kernel of the trace is joined through its `hlo_op` to the
compiled HLO instruction it runs (its op_name gives the stage and the module scope) and the
chunk is summed up:

* wall_ms (the traced call), busy_ms (the union of the kernels' intervals), busy_share;
* kernels per iteration and their mean length;
* per stage (rollout, build_batch, update, other): kernels, busy ms and span ms per
  iteration (span: first to last kernel of each stretch of the stage, gaps included);
* inside the rollout and the update: ms per iteration by kind of kernel (gemm, copy,
  gather/scatter, reduce, other fusion) and the instructions and module scopes that take
  the most (rollout_* and update_* keys);
* the names that joined no instruction (unmatched_top), which say why a stage is missing;
* state_sha256, the digest of the learner state after the three calls, and repeat_identical,
  whether the same three calls from a fresh init give it again: two processes under different
  XLA flags (the row records them) ran the same arithmetic where their digests agree.

On the CPU (tests) the "kernels" are XLA's thunks on the host threads. The persistent
compilation cache is off here: a program a worker cached would bring the worker's metadata,
without the stage names.

    python -m bench.kernel_trace --family tasrp:7 macpo:3 --chunk 5
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import hashlib
import os
import re
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple
from unittest import mock

import jax
import numpy as np

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.batch_throughput import family_members, parse_family, require_members
from bench.common import provenance, write_result
from tasrp.training import train as train_module
from tasrp.training.train import Trainer

STAGES = ("rollout", "build_batch", "update")
DETAILED_STAGES = ("rollout", "update")  # stages whose instructions and scopes a row lists
TOP = 25
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_LOOP_SCOPES = {"while", "body", "cond", "closed_call", "vmap()"}


class Instruction(NamedTuple):
    """What the compiled HLO says about one instruction (a kernel's `hlo_op`)."""

    kind: str
    stage: str
    op_name: str
    scope: str


UNKNOWN = Instruction("other", "other", "", "?")  # a kernel that joins no instruction


class Kernel(NamedTuple):
    """One device activity of the trace: its hlo_op, start and length (ns)."""

    hlo_op: str
    start_ns: float
    duration_ns: float


def _scoped(name: str, fn: Callable) -> Callable:
    def run(*args: Any, **kwargs: Any) -> Any:
        with jax.named_scope(name):
            return fn(*args, **kwargs)

    return run


@contextlib.contextmanager
def _stage_scopes() -> Iterator[None]:
    """The trainer's three stages under named scopes while the program is traced."""
    build_algorithm = train_module.build_algorithm

    def scoped_algorithm(*args: Any, **kwargs: Any) -> Any:
        algorithm = build_algorithm(*args, **kwargs)
        return dataclasses.replace(algorithm, update=_scoped("update", algorithm.update))

    with (
        mock.patch.object(train_module, "collect_rollout",
                          _scoped("rollout", train_module.collect_rollout)),
        mock.patch.object(train_module, "build_batch",
                          _scoped("build_batch", train_module.build_batch)),
        mock.patch.object(train_module, "build_algorithm", scoped_algorithm),
    ):
        yield


def kind_of(name: str, text: str) -> str:
    """The kind of work an HLO instruction (`name = text`) launches."""
    whole, name = f"{name} {text}".lower(), name.lower()
    if any(word in whole for word in ("gemm", "cublas", " dot(", "convolution")):
        return "gemm"
    if "gather" in name or "scatter" in name:
        return "gather/scatter"
    if "transpose" in name or "copy" in name:
        return "copy"
    if "reduce" in name:
        return "reduce"
    return "other"


def scope_of(op_name: str) -> str:
    """The op_name without the program, loop and stage levels and without its primitive:
    the module path that issued it, e.g. `transpose(jvp(ValueCritic))/torso/Dense_1`."""
    parts = [p for p in op_name.split("/")[:-1] if p not in _LOOP_SCOPES]
    for stage in STAGES:
        if stage in parts:
            parts = parts[parts.index(stage) + 1:]
    return "/".join(p for p in parts if not p.startswith("jit(run")) or "(top level)"


def parse_hlo(text: str) -> dict[str, Instruction]:
    """instruction name -> Instruction, for every instruction of the optimised HLO text."""
    instructions = {}
    for line in text.splitlines():
        match = _INSTRUCTION.match(line)
        if not match:
            continue
        name, rest = match.groups()
        match_name = _OP_NAME.search(rest)
        op_name = match_name.group(1) if match_name else ""
        scopes = op_name.split("/")
        stage = next((s for s in STAGES if s in scopes), "other")
        instructions[name] = Instruction(kind_of(name, rest), stage, op_name, scope_of(op_name))
    return instructions


def device_kernels(xspace_path: Path) -> tuple[list[Kernel], list[str]]:
    """The trace's device kernels (each GPU plane's stream lines; on the CPU the host
    events that carry an hlo_op) and the names of the lines they came from."""
    from jax.profiler import ProfileData

    profile = ProfileData.from_file(str(xspace_path))
    planes = [p for p in profile.planes if p.name.startswith("/device:")]
    on_host = not planes
    if on_host:
        planes = [p for p in profile.planes if p.name == "/host:CPU"]
    kernels, lines = [], set()
    for plane in planes:
        # A device plane's kernels are on its stream lines; lines derived from them (XLA
        # modules and ops, steps) would count each kernel again.
        streams = [line for line in plane.lines if line.name.startswith("Stream")]
        for line in streams or plane.lines:
            for event in line.events:
                stats = dict(event.stats)
                hlo_op = stats.get("hlo_op")
                if hlo_op is None and on_host:
                    continue
                kernels.append(Kernel(str(hlo_op or event.name), event.start_ns,
                                      event.duration_ns))
                lines.add(f"{plane.name}|{line.name}")
    return kernels, sorted(lines)


def busy_ns(kernels: Iterable[Kernel]) -> float:
    """Length of the union of the kernels' intervals."""
    total, end = 0.0, float("-inf")
    for kernel in sorted(kernels, key=lambda k: k.start_ns):
        stop = kernel.start_ns + kernel.duration_ns
        total += max(0.0, stop - max(kernel.start_ns, end))
        end = max(end, stop)
    return total


def stage_spans_ns(kernels: list[Kernel], stage_of: Callable[[Kernel], str]) -> dict[str, float]:
    """Per stage, the time from the first to the last kernel of each of its stretches on
    the timeline (kernels of one stage in a row), summed: its share of the wall, gaps
    between its kernels included."""
    spans: collections.Counter[str] = collections.Counter()
    stage, first, last = None, 0.0, 0.0
    for kernel in sorted(kernels, key=lambda k: k.start_ns):
        this = stage_of(kernel)
        if this != stage:
            if stage is not None:
                spans[stage] += last - first
            stage, first, last = this, kernel.start_ns, kernel.start_ns
        last = max(last, kernel.start_ns + kernel.duration_ns)
    if stage is not None:
        spans[stage] += last - first
    return dict(spans)


def _time_and_calls(
    kernels: Iterable[Kernel],
) -> tuple[collections.Counter[str], collections.Counter[str]]:
    """Per hlo_op: the kernels' summed length (ns) and their number."""
    time_ns: collections.Counter[str] = collections.Counter()
    calls: collections.Counter[str] = collections.Counter()
    for kernel in kernels:
        time_ns[kernel.hlo_op] += kernel.duration_ns
        calls[kernel.hlo_op] += 1
    return time_ns, calls


def stage_detail(
    kernels: list[Kernel], hlo: dict[str, Instruction], iterations: int
) -> dict[str, Any]:
    """One stage's kernels per iteration: ms by kind of kernel, the TOP instructions and
    the TOP module scopes that take the most."""
    per_iteration = 1e-6 / iterations
    kinds: collections.Counter[str] = collections.Counter()
    by_scope: collections.Counter[str] = collections.Counter()
    for kernel in kernels:
        instruction = hlo.get(kernel.hlo_op, UNKNOWN)
        kinds[instruction.kind] += kernel.duration_ns
        by_scope[instruction.scope] += kernel.duration_ns
    by_op, counts = _time_and_calls(kernels)
    return {
        "kinds_ms": {kind: ns * per_iteration for kind, ns in kinds.most_common()},
        "top_ops": [
            {
                "hlo_op": op,
                "ms": ns * per_iteration,
                "calls": counts[op] / iterations,
                "kind": hlo.get(op, UNKNOWN).kind,
                "scope": hlo.get(op, UNKNOWN).scope,
            }
            for op, ns in by_op.most_common(TOP)
        ],
        "top_scopes_ms": {scope: ns * per_iteration for scope, ns in by_scope.most_common(TOP)},
    }


def summarise(
    kernels: list[Kernel], hlo: dict[str, Instruction], iterations: int, wall_s: float
) -> dict[str, Any]:
    """The row of one traced chunk of `iterations` iterations (times per iteration in ms)."""
    def instruction_of(kernel: Kernel) -> Instruction:
        return hlo.get(kernel.hlo_op, UNKNOWN)

    per_iteration = 1e-6 / iterations
    busy = busy_ns(kernels)
    by_stage: dict[str, list[Kernel]] = collections.defaultdict(list)
    for kernel in kernels:
        by_stage[instruction_of(kernel).stage].append(kernel)
    spans = stage_spans_ns(kernels, lambda kernel: instruction_of(kernel).stage)
    unmatched_ns, unmatched_calls = _time_and_calls([k for k in kernels if k.hlo_op not in hlo])
    return {
        "wall_ms": 1e3 * wall_s / iterations,
        "busy_ms": busy * per_iteration,
        "busy_share": busy / (1e9 * wall_s) if wall_s else None,
        "kernels": len(kernels) / iterations,
        "mean_kernel_us": 1e-3 * sum(k.duration_ns for k in kernels) / max(len(kernels), 1),
        "matched_share": sum(k.hlo_op in hlo for k in kernels) / max(len(kernels), 1),
        "stages": {
            stage: {
                "kernels": len(members) / iterations,
                "busy_ms": busy_ns(members) * per_iteration,
                "span_ms": spans.get(stage, 0.0) * per_iteration,
            }
            for stage, members in sorted(by_stage.items())
        },
        **{
            f"{stage}_{key}": value
            for stage in DETAILED_STAGES
            for key, value in stage_detail(by_stage.get(stage, []), hlo, iterations).items()
        },
        "unmatched_top": [
            {"name": name, "ms": ns * per_iteration, "calls": unmatched_calls[name] / iterations}
            for name, ns in unmatched_ns.most_common(TOP)
        ],
    }


def state_digest(state: Any) -> str:
    """sha256 of every leaf of a pytree's values, in tree order (equal digests: equal bits)."""
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(jax.device_get(state)):  # one transfer for the whole tree
        digest.update(np.ascontiguousarray(leaf).tobytes())
    return digest.hexdigest()


def trace_family(lead: str, size: int, experiments: Path, num_envs: int | None,
                 chunk: int, trace_dir: Path) -> dict[str, Any]:
    """Compile, warm up and trace one chunk of the batch of `size` of `lead`'s family."""
    configs = family_members(lead, experiments, num_envs)
    require_members(lead, size, configs)
    configs = configs[:size]
    trainer = Trainer(configs[0])
    start = time.perf_counter()
    with _stage_scopes():
        lowered = trainer.chunk_function(chunk, batched=True).lower(trainer.state_template(size))
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    hlo = parse_hlo(compiled.as_text())

    def timed_call(state: Any) -> tuple[Any, float]:
        start = time.perf_counter()
        state, _ = jax.block_until_ready(compiled(state))
        return state, time.perf_counter() - start

    state, _ = timed_call(trainer.init_batch(configs))  # warm-up
    state, untraced_s = timed_call(state)
    log_dir = trace_dir / f"{lead}-{size}"
    jax.profiler.start_trace(str(log_dir))
    state, wall_s = timed_call(state)
    jax.profiler.stop_trace()
    kernels, lines = device_kernels(next(log_dir.rglob("*.xplane.pb")))
    again = trainer.init_batch(configs)
    for _ in range(3):
        again, _ = timed_call(again)
    digest = state_digest(state)
    return {
        "family": lead,
        "batch": size,
        "num_envs": configs[0].train.num_envs,
        "chunk": chunk,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "compile_s": compile_s,
        "env_steps_per_s": size * trainer.steps_per_iteration * chunk / wall_s,
        "untraced_wall_ms": 1e3 * untraced_s / chunk,
        "untraced_env_steps_per_s": size * trainer.steps_per_iteration * chunk / untraced_s,
        **summarise(kernels, hlo, chunk, wall_s),
        "state_sha256": digest,
        "repeat_identical": state_digest(again) == digest,
        "trace_lines": lines[:20],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--family", type=parse_family, nargs="+", default=[("tasrp", [7])],
        help="a batch key's lead algorithm and the batch sizes, e.g. tasrp:7 macpo:3",
    )
    parser.add_argument("--num-envs", type=int, default=None, help="default: the grids' 1,024")
    parser.add_argument("--chunk", type=int, default=5, help="iterations in the traced call")
    parser.add_argument("--experiments", type=Path, default=Path("experiments"))
    parser.add_argument("--name", default="kernel_trace")
    args = parser.parse_args()
    if args.chunk < 1:
        parser.error("--chunk must be >= 1")
    jax.config.update("jax_enable_compilation_cache", False)
    result: dict[str, Any] = {**provenance(), "benchmark": "kernel_trace", "rows": []}
    with tempfile.TemporaryDirectory() as trace_dir:
        for lead, sizes in args.family:
            for size in sizes:
                result["rows"].append(trace_family(
                    lead, size, args.experiments, args.num_envs, args.chunk, Path(trace_dir)))
                write_result(args.name, result)  # after every row: a cut command keeps them


if __name__ == "__main__":
    main()
