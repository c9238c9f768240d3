"""Environment step rate against the bare MJX step of the same model (issue 2 benchmark).

For each env count: the bare MJX pipeline step (two physics steps, the same ctrl every
step) and the full environment step (observation, layouts, target, noise, rewards,
auto-reset) under `lax.scan` of 24 actions, as the training rollout runs it. Compile
time is excluded; each figure is the best of `--repeats` timed calls.

`--breakdown` also times pieces of the full step under the same scan and the same
random actions, to say where the gap between the full step and the bare MJX step goes
(issue 2). Per piece: steps/s, ms per action-step (one step of all envs) and
`*_gap_share`, the fraction of (full - bare) time it explains:

* `transition`: `vmap(env.transition)`, the step without any reset (physics, target,
  events, reward, cost, observation, global state); share = (transition - bare) / gap.
* `compact_reset_only`: one round of the compacted reset (`reset_compacted`) alone, with
  the mean number of done envs per step of the full run (`compact_done_envs`, at most the
  slots); share = its time x `reset_rounds_per_step` / gap. The step runs one round, more
  on steps where more than `reset_slots` envs finish (`max_done_envs` says if any did).
* `observation`: observation parts, encoding and global state of the vmapped states
  (part of `transition`); share = its time / gap.
* `actions`: drawing the benchmark's random actions (also inside `transition` and the
  full step, not in the bare step: a benchmark artefact); share = its time / gap.
* `step_one_round`: the full step capped at its first reset round (`max_rounds=1`; exact
  only while no step has more than `reset_slots` done envs); share = (full -
  step_one_round) / gap, what the loop and its extra rounds cost.
* `rest_gap_share`: (full - transition - compact_reset_only x rounds) / gap, the glue
  left over (the done count and ranks, the loop's predicate).

    python bench/env_throughput.py --envs 1024 4096 16384 65536 --scenario mixed
    python bench/env_throughput.py --envs 1024 16384 --repeats 3 --breakdown
    python bench/env_throughput.py --envs 1024 --breakdown --warmup 200   # past the crash wave
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from jax import Array

import tasrp  # noqa: F401  (sets the CPU XLA flag before the jax backend starts)
from bench.common import peak_memory_mib, provenance, write_result
from tasrp.env import make_env
from tasrp.env.batched import BatchedPursuitEnv
from tasrp.env.observation import global_state
from tasrp.env.target import TargetState

ROLLOUT = 24


Call = tuple[Callable[[Any], Any], Any]  # a jitted function and its argument


def best_times(calls: dict[str, Call], repeats: int) -> dict[str, float]:
    """Best of `repeats` timed calls of each `fn(arg)`, after one untimed (compiling) call.

    The calls take turns, one of each per round, so that a change in the machine's load
    (a shared CPU) weighs on all of them alike rather than on whichever ran at that time:
    the breakdown compares them with each other.
    """
    for fn, arg in calls.values():
        jax.block_until_ready(fn(arg))
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, (fn, arg) in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(arg))
            times[name].append(time.perf_counter() - start)
    return {name: min(ts) for name, ts in times.items()}


def measure(
    num_envs: int,
    scenario: str,
    noise: str,
    repeats: int,
    per_env_reset: bool,
    reset_slots: int | None = None,
    breakdown: bool = False,
    warmup: int = 0,
) -> dict[str, float]:
    """One row: bare MJX and full env step rates at `num_envs` (and the breakdown), timed
    from the common reset or, with `warmup` > 0, from the state `warmup` random actions later."""
    env = make_env(scenario=scenario, noise=noise)
    batched = BatchedPursuitEnv(env, num_envs, reset_slots)
    state = jax.jit(batched.reset)(jax.random.PRNGKey(0))
    # Random actions around hover, so that envs crash and reset. From the common start no
    # env finishes in the first ~13 steps, then a wave of crashes rises to ~7 % of the envs
    # a step (1.45 % on average over the 24 steps).
    noise_key = jax.random.PRNGKey(1)
    base = jnp.array([env.params.hover_command, 0.0, 0.0, 0.0])

    def actions(t: Array) -> Array:
        return base + 0.3 * jax.random.normal(jax.random.fold_in(noise_key, t), (num_envs, 2, 4))

    if warmup:
        # Past the crash wave the envs' episodes are out of step with each other, as in a
        # training run, so every timed step sees a steady share of done envs.
        @jax.jit
        def warm(st: State) -> State:
            def body(carry: State, t: Array) -> tuple[State, None]:
                return batched.step(carry, actions(ROLLOUT + t)), None

            return jax.lax.scan(body, st, jnp.arange(warmup))[0]

        state = warm(state)

    @jax.jit
    def bare(pipeline_state):
        ctrl = jnp.tile(jnp.array([0.027 * 9.81, 0.0, 0.0, 0.0]), (num_envs, 2))

        def body(ps, _):
            return jax.vmap(env.pipeline_step)(ps, ctrl), None

        return jax.lax.scan(body, pipeline_state, None, ROLLOUT)[0]

    @jax.jit
    def full(st):
        def body(carry, t):
            nxt = batched.step(carry, actions(t))
            return nxt, nxt.done.sum()

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))

    @jax.jit
    def per_env(st):
        def body(carry, t):
            nxt = jax.vmap(env.step)(carry, actions(t))
            return nxt, nxt.done.sum()

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))

    steps = num_envs * ROLLOUT
    done_counts = jax.device_get(full(state)[1])  # [ROLLOUT] done envs per step
    calls: dict[str, Call] = {"bare": (bare, state.pipeline_state), "full": (full, state)}
    if per_env_reset:
        calls["per_env"] = (per_env, state)
    if breakdown:
        calls.update(breakdown_calls(batched, state, actions, done_counts))
    times = best_times(calls, repeats)
    t_bare, t_full = times["bare"], times["full"]
    resets = float(done_counts.sum()) / steps
    row = {
        "num_envs": num_envs,
        "reset_slots": batched.reset_slots,
        "warmup_actions": warmup,
        "bare_mjx_steps_per_s": steps / t_bare,
        "env_steps_per_s": steps / t_full,
        "ratio_to_bare": t_bare / t_full,
        "done_fraction_per_step": resets,
        "peak_gpu_mib": peak_memory_mib(),
    }
    if per_env_reset:
        row["env_vmap_autoreset_steps_per_s"] = steps / times["per_env"]
    if breakdown:
        row.update(breakdown_columns(times, batched, done_counts))
    return row


BREAKDOWN = ("transition", "compact_reset_only", "observation", "actions", "step_one_round")


def breakdown_calls(
    batched: BatchedPursuitEnv,
    state: State,
    actions: Callable[[Array], Array],
    done_counts: np.ndarray,
) -> dict[str, Call]:
    """The pieces of the module docstring, jitted with their arguments, for one env count.

    Every piece runs under the same ROLLOUT-step scan as the full step and carries its
    result from step to step (or reads per-step inputs), so XLA can neither hoist it out
    of the loop nor drop it.
    """
    env, num_envs = batched.env, batched.num_envs
    transition = jax.vmap(env.transition)

    @jax.jit
    def transition_only(st: State) -> State:
        # No reset: envs that finish keep stepping. From a fresh reset the episode counter
        # stays far below the 1000-action limit, and the physics (contacts off) costs the
        # same whatever the state, so nothing needs clamping.
        def body(carry: State, t: Array) -> tuple[State, None]:
            return transition(carry, actions(t))[0], None

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))[0]

    done_envs = compact_done_envs(batched, done_counts)
    done_mask = jnp.arange(num_envs) % (num_envs // done_envs) == 0
    done_mask = done_mask & (jnp.cumsum(done_mask) <= done_envs)
    stepped, reset_keys = jax.jit(transition)(state, actions(jnp.asarray(0)))

    @jax.jit
    def compact_only(st: State) -> State:
        def body(carry: State, t: Array) -> tuple[State, None]:
            # Other keys and other done envs every step, as in a real rollout (a cheap
            # integer xor: the real step's keys come from the transition's split).
            keys = reset_keys ^ t.astype(reset_keys.dtype)
            return batched.reset_compacted(carry, keys, jnp.roll(done_mask, t)), None

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))[0]

    # Per-step physical states of a transition rollout, read back one step at a time.
    @jax.jit
    def physical_rollout(st: State) -> dict[str, Array]:
        def body(carry: State, t: Array) -> tuple[State, dict[str, Array]]:
            nxt = transition(carry, actions(t))[0]
            names = ("target_pos", "target_vel", "obstacles")
            return nxt, {
                "qpos": nxt.pipeline_state.qpos,
                "qvel": nxt.pipeline_state.qvel,
                **{k: nxt.info[k] for k in names},
            }

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))[1]

    def observe(key: Array, x: dict[str, Array]) -> tuple[Array, Array]:
        target = TargetState(x["target_pos"], x["target_vel"], jnp.zeros(()), jnp.zeros(3))
        phys = env._physical(x["qpos"], x["qvel"], target, x["obstacles"])
        return env._observe(key, phys), global_state(phys, env.params)

    obs_key = jax.random.PRNGKey(2)

    @jax.jit
    def observation_only(xs: dict[str, Array]) -> tuple[Array, Array]:
        def body(carry: tuple[Array, Array], x: tuple[Array, dict[str, Array]]):
            t, phys = x
            keys = jax.random.split(jax.random.fold_in(obs_key, t), num_envs)
            return jax.vmap(observe)(keys, phys), None

        init = (state.obs, state.info["global_state"])
        return jax.lax.scan(body, init, (jnp.arange(ROLLOUT), xs))[0]

    @jax.jit
    def actions_only(total: Array) -> Array:
        def body(carry: Array, t: Array) -> tuple[Array, None]:
            return carry + actions(t), None

        return jax.lax.scan(body, total, jnp.arange(ROLLOUT))[0]

    @jax.jit
    def step_one_round(st: State) -> tuple[State, Array]:
        def body(carry: State, t: Array) -> tuple[State, Array]:
            nxt = batched.step(carry, actions(t), max_rounds=1)
            return nxt, nxt.done.sum()

        return jax.lax.scan(body, st, jnp.arange(ROLLOUT))

    calls: dict[str, Call] = {
        "transition": (transition_only, state),
        "compact_reset_only": (compact_only, stepped),
        "observation": (observation_only, physical_rollout(state)),
        "actions": (actions_only, jnp.zeros((num_envs, 2, 4))),
        "step_one_round": (step_one_round, state),
    }
    assert tuple(calls) == BREAKDOWN
    return calls


def breakdown_columns(
    times: dict[str, float], batched: BatchedPursuitEnv, done_counts: np.ndarray
) -> dict[str, float]:
    """The breakdown's columns from the best times of `bare`, `full` and the pieces."""
    t_bare, t_full, num_envs = times["bare"], times["full"], batched.num_envs
    done_envs = compact_done_envs(batched, done_counts)
    # The step's reset rounds: one on every step, ceil(done / slots) where more finish.
    slots = batched.reset_slots
    rounds = float(np.maximum(1, -(-done_counts.astype(int) // slots)).mean())
    gap = t_full - t_bare
    explained = {
        "transition": times["transition"] - t_bare,
        "compact_reset_only": times["compact_reset_only"] * rounds,
        "observation": times["observation"],
        "actions": times["actions"],
        "step_one_round": t_full - times["step_one_round"],
    }
    steps = num_envs * ROLLOUT
    row: dict[str, float] = {
        "bare_ms_per_step": 1e3 * t_bare / ROLLOUT,
        "env_ms_per_step": 1e3 * t_full / ROLLOUT,
        "compact_done_envs": done_envs,
        "max_done_envs": int(done_counts.max()),
        "reset_rounds_per_step": rounds,
    }
    for name in BREAKDOWN:
        seconds = times[name]
        row[f"{name}_steps_per_s"] = steps / seconds
        row[f"{name}_ms_per_step"] = 1e3 * seconds / ROLLOUT
        row[f"{name}_gap_share"] = explained[name] / gap
    rest = t_full - times["transition"] - times["compact_reset_only"] * rounds
    row["rest_gap_share"] = rest / gap
    return row


def compact_done_envs(batched: BatchedPursuitEnv, done_counts: np.ndarray) -> int:
    """Done envs per step for `compact_reset_only`: the full run's mean, at least one, at
    most the slots (a round's cost does not depend on how many of its slots are used)."""
    return int(min(batched.reset_slots, max(1, round(float(done_counts.mean())))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    parser.add_argument("--scenario", default="mixed")
    parser.add_argument("--noise", default="clean")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--name", default="env_throughput")
    parser.add_argument(
        "--reset-slots",
        type=int,
        nargs="+",
        default=[0],
        help="compacted reset slots to try per size (0: the env's default, max(4, B/32))",
    )
    parser.add_argument(
        "--per-env-reset",
        action="store_true",
        help="also time vmap(env.step), every env drawing its reset layout each step",
    )
    parser.add_argument(
        "--breakdown",
        action="store_true",
        help="also time the step's pieces (transition, compacted reset, observation, ...)",
    )
    parser.add_argument(
        "--warmup",
        type=int,
        default=0,
        help="random actions to run (untimed) before timing, so episodes are out of step",
    )
    args = parser.parse_args()
    if args.warmup < 0:
        parser.error(f"--warmup must be >= 0, got {args.warmup}")
    header = {
        "benchmark": "env_throughput",
        **provenance(),
        "scenario": args.scenario,
        "noise": args.noise,
        "rollout": ROLLOUT,
    }
    rows = []
    for n in args.envs:
        for slots in args.reset_slots:
            options = (args.scenario, args.noise, args.repeats, args.per_env_reset, slots or None)
            rows.append(measure(n, *options, breakdown=args.breakdown, warmup=args.warmup))
        # Written after every size, so a time limit that cuts a later size keeps the earlier.
        write_result(args.name, {**header, "rows": rows})


if __name__ == "__main__":
    main()
