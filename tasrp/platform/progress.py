"""What `tasrp status` and `tasrp run` show: per-experiment counts, per-run progress and
phase, ETAs, live bars on a terminal and plain progress lines elsewhere.

A snapshot is read in one short read transaction (`tasrp.store.status_queries`); rendering
never touches the database.
ETA of a run: remaining env steps / its last reported throughput. Overall ETA: remaining
env steps of every unfinished run / the summed throughput of the running ones.

A running run's phase comes from what its worker already writes (docs/platform.md
"Progress"): `compiling` until its attempt's first training chunk reports progress,
`training` after, `evaluating` once every whole iteration of its budget is trained (scenario
k of n: k = 1 + the scenarios with evaluation rows, at most n = its `config.eval`'s), and
`stale` once its lease expired. Workers log the same lines (`tasrp.platform.worker`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Hashable
from dataclasses import asdict, dataclass
from typing import Any

from tasrp.config import VALIDATION_SCENARIOS
from tasrp.store.database import Database
from tasrp.store.schema import RUN_STATUSES
from tasrp.store.status_queries import RUN_PROGRESS_COLUMNS, run_status_row, status_rows


@dataclass(frozen=True)
class RunProgress:
    """One run as the status view needs it."""

    id: int
    algorithm: str
    scenario: str
    noise: str
    seed: int
    status: str
    attempts: int
    max_attempts: int
    worker_id: str | None
    env_steps_done: int
    total_env_steps: int
    steps_per_second: float | None
    lease_left_s: float | None
    wall_time_s: float
    error: str | None
    # Env steps of the budget's whole iterations (what training reaches; the budget's
    # remainder below one iteration is never trained).
    trained_env_steps: int = 0
    # env_steps_done when the open attempt started (None when no attempt is open).
    attempt_env_steps_start: int | None = None
    # Distinct scenarios with evaluation rows, of the `evaluation_scenarios` its config
    # evaluates.
    scenarios_evaluated: int = 0
    evaluation_scenarios: int = len(VALIDATION_SCENARIOS)

    @property
    def phase(self) -> str:
        """queued, compiling, training, evaluating, stale, done or failed (module docstring)."""
        if self.status != "running":
            return self.status
        if self.stale:
            return "stale"
        if self.env_steps_done >= self.trained_env_steps:
            return "evaluating"
        if self.attempt_env_steps_start is not None and (
            self.env_steps_done <= self.attempt_env_steps_start
        ):
            return "compiling"
        return "training"

    @property
    def evaluating_scenario(self) -> int | None:
        """While evaluating, the scenario being evaluated, 1..evaluation_scenarios: the one
        after those with rows (a resumed attempt evaluates all again, so its count runs
        ahead of it until it catches up); else None."""
        if self.phase != "evaluating":
            return None
        return min(self.scenarios_evaluated + 1, self.evaluation_scenarios)

    @property
    def phase_text(self) -> str:
        """The phase as displays show it: 'evaluating scenario 2 of 3', else `phase`."""
        scenario = self.evaluating_scenario
        if scenario is None:
            return self.phase
        return f"evaluating scenario {scenario} of {self.evaluation_scenarios}"

    @property
    def label(self) -> str:
        return f"run {self.id} {self.algorithm} {self.scenario} {self.noise} s{self.seed}"

    @property
    def shown_env_steps(self) -> int:
        """Env steps as displays show them: the whole budget once done (training stops at
        its whole iterations)."""
        return self.total_env_steps if self.status == "done" else self.env_steps_done

    @property
    def remaining_env_steps(self) -> int:
        return 0 if self.status == "done" else max(0, self.total_env_steps - self.env_steps_done)

    @property
    def stale(self) -> bool:
        """Running on the books but its lease expired: its worker stopped renewing it (dead
        or cut off) and the next claim by any worker reclaims it."""
        return self.status == "running" and self.lease_left_s is not None and self.lease_left_s < 0

    @property
    def shown_status(self) -> str:
        """The status as `tasrp status` shows it: `stale` for a running run whose lease expired."""
        return "stale" if self.stale else self.status

    @property
    def eta_s(self) -> float | None:
        if self.status != "running" or self.stale or not self.steps_per_second:
            return None
        return self.remaining_env_steps / self.steps_per_second

    def as_dict(self) -> dict[str, Any]:
        return {
            **asdict(self), "stale": self.stale, "phase": self.phase,
            "evaluating_scenario": self.evaluating_scenario, "phase_text": self.phase_text,
            "eta_s": self.eta_s,
        }


@dataclass(frozen=True)
class StatusSnapshot:
    """Counts per experiment and the runs in scope (one experiment, or all)."""

    experiments: dict[str, dict[str, int]]
    runs: tuple[RunProgress, ...]

    def counts(self) -> dict[str, int]:
        total = {status: 0 for status in RUN_STATUSES}
        for run in self.runs:
            total[run.status] += 1
        return total

    @property
    def live_runs(self) -> tuple[RunProgress, ...]:
        """Running runs whose workers still hold their leases."""
        return tuple(r for r in self.runs if r.status == "running" and not r.stale)

    @property
    def stale_runs(self) -> tuple[RunProgress, ...]:
        return tuple(r for r in self.runs if r.stale)

    @property
    def throughput(self) -> float:
        return sum(r.steps_per_second or 0.0 for r in self.live_runs)

    @property
    def eta_s(self) -> float | None:
        unfinished = [r for r in self.runs if r.status in ("queued", "running")]
        remaining = sum(r.remaining_env_steps for r in unfinished)
        if remaining == 0:
            return 0.0
        return remaining / self.throughput if self.throughput > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "experiments": self.experiments,
            "counts": self.counts(),
            "throughput": self.throughput,
            "eta_s": self.eta_s,
            "runs": [r.as_dict() for r in self.runs],
        }


def read_status(db: Database, experiment: str | None = None) -> StatusSnapshot:
    """Counts for every experiment; runs of `experiment` (every run when None).

    KeyError if `experiment` does not exist.
    """
    names, per_experiment, rows = status_rows(db, experiment)
    experiments = {name: {status: 0 for status in RUN_STATUSES} for name in names}
    for name, status, count in per_experiment:
        experiments[name][status] = count
    runs = tuple(_run_progress(row) for row in rows)
    return StatusSnapshot(experiments=experiments, runs=runs)


def read_run(db: Database, run_id: int) -> RunProgress:
    """One run as `read_status` shows it; KeyError if there is no such run."""
    return _run_progress(run_status_row(db, run_id))


def _run_progress(row: dict[str, Any]) -> RunProgress:
    """A status row as RunProgress; lease and open attempt count only while it runs."""
    running = row["status"] == "running"
    return RunProgress(
        **{column: row[column] for column in RUN_PROGRESS_COLUMNS if column != "config_json"},
        lease_left_s=row["lease_left_s"] if running else None,
        trained_env_steps=trained_env_steps(row["config_json"], row["total_env_steps"]),
        attempt_env_steps_start=row["attempt_env_steps_start"] if running else None,
        scenarios_evaluated=row["scenarios_evaluated"],
        evaluation_scenarios=evaluation_scenarios(row["config_json"]),
    )


def trained_env_steps(config_json: str, total_env_steps: int) -> int:
    """The env steps training reaches: the budget's whole iterations of num_envs x rollout
    (tasrp.config.TrainConfig.num_iterations)."""
    train = json.loads(config_json).get("train", {})
    per_iteration = int(train.get("num_envs", 1)) * int(train.get("rollout_length", 1))
    return per_iteration * max(1, total_env_steps // per_iteration)


def evaluation_scenarios(config_json: str) -> int:
    """The scenarios a run evaluates (`tasrp.config.EvalConfig.scenarios`)."""
    return len(json.loads(config_json).get("eval", {}).get("scenarios", VALIDATION_SCENARIOS))


def format_duration(seconds: float | None) -> str:
    """'1h02m', '3m05s', '42s'; '-' when unknown."""
    if seconds is None or math.isnan(seconds):
        return "-"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


def format_steps(steps: float) -> str:
    """Env steps with an SI suffix: 1.2M, 384k, 512."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(steps) >= scale:
            return f"{steps / scale:.3g}{suffix}"
    return f"{steps:.0f}"


def experiments_table(snapshot: StatusSnapshot) -> Any:
    """A rich Table of run counts per experiment."""
    from rich.table import Table

    table = Table(title="experiments")
    for column in ("experiment", *RUN_STATUSES, "total"):
        table.add_column(column, justify="left" if column == "experiment" else "right")
    for name, counts in snapshot.experiments.items():
        table.add_row(name, *(str(counts[s]) for s in RUN_STATUSES), str(sum(counts.values())))
    return table


def runs_table(runs: tuple[RunProgress, ...] | list[RunProgress], title: str = "runs") -> Any:
    """A rich Table with one row per run: identity, status (a running run's phase),
    progress, throughput, ETA."""
    from rich.table import Table

    table = Table(title=title)
    table.add_column("id", justify="right", no_wrap=True)
    table.add_column("algorithm layouts noise seed", no_wrap=True)
    for column in ("status", "tries", "env steps", "steps/s", "ETA"):
        table.add_column(column, no_wrap=True)
    table.add_column("worker", overflow="fold")
    for run in runs:
        table.add_row(
            str(run.id),
            f"{run.algorithm} {run.scenario} {run.noise} s{run.seed}",
            "[yellow]stale (lease expired)[/yellow]" if run.stale else run.phase_text,
            f"{run.attempts}/{run.max_attempts}",
            f"{format_steps(run.env_steps_done)}/{format_steps(run.total_env_steps)}",
            "-" if run.steps_per_second is None else format_steps(run.steps_per_second),
            format_duration(run.eta_s),
            run.worker_id or "-",
        )
    return table


def progress_line(
    label: str, phase: str, env_steps_done: int, total_env_steps: int,
    steps_per_second: float | None, eta_s: float | None = None,
) -> str:
    """One plain progress line, e.g. 'run 2 mappo mixed clean s1: training 384/1.15k env
    steps (33 %), 100 steps/s, ETA 7s' (`run_line` of a run: `tasrp run`'s output and
    worker logs)."""
    share = 100 * env_steps_done / total_env_steps if total_env_steps else 0.0
    line = (
        f"{label}: {phase} {format_steps(env_steps_done)}/{format_steps(total_env_steps)} "
        f"env steps ({share:.0f} %)"
    )
    if phase in ("training", "compiling") and steps_per_second:
        line += f", {format_steps(steps_per_second)} steps/s, ETA {format_duration(eta_s)}"
    return line


def run_line(run: RunProgress) -> str:
    """A run's progress line: its phase text and env steps (the budget once done)."""
    return progress_line(run.label, run.phase_text, run.shown_env_steps, run.total_env_steps,
                         run.steps_per_second, run.eta_s)


def overall_line(name: str, snapshot: StatusSnapshot) -> str:
    """The grid's progress line: runs finished of all, failures, live throughput, ETA."""
    counts = snapshot.counts()
    finished = counts["done"] + counts["failed"]
    line = f"{name}: {finished}/{len(snapshot.runs)} runs finished"
    if counts["failed"]:
        line += f" ({counts['failed']} failed)"
    if snapshot.live_runs:
        line += (
            f", {format_steps(snapshot.throughput)} steps/s, "
            f"ETA {format_duration(snapshot.eta_s)}"
        )
    return line


class ProgressCadence:
    """Decides when a plain progress line is due: the first report of a key, a change of
    phase, each further `every_fraction` of the budget, or `every_s` since the last line."""

    def __init__(self, every_s: float = 30.0, every_fraction: float = 0.1) -> None:
        self.every_s = every_s
        self.every_fraction = every_fraction
        self._last: dict[Hashable, tuple[float, int, str]] = {}

    def due(self, key: Hashable, fraction: float, phase: str, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        step = int(fraction / self.every_fraction + 1e-9)
        last = self._last.get(key)
        unchanged = last is not None and phase == last[2] and step <= last[1]
        if unchanged and now - last[0] < self.every_s:
            return False
        self._last[key] = (now, step, phase)
        return True

    def run_line(self, run: RunProgress, now: float | None = None) -> str | None:
        """`run_line(run)` when a line of the run is due (keyed by its id, a new phase text
        is a change of phase), else None."""
        done, total = run.shown_env_steps, run.total_env_steps
        fraction = done / total if total else 1.0
        return run_line(run) if self.due(run.id, fraction, run.phase_text, now) else None


class ProgressLines:
    """Plain progress lines for a log or pipe: per run once it runs (and once when it ends),
    and one for the grid, each at `ProgressCadence`'s pace."""

    def __init__(self, name: str, write: Any, cadence: ProgressCadence | None = None) -> None:
        self.name = name
        self.write = write
        self.cadence = cadence or ProgressCadence()
        self._followed: set[int] = set()

    def update(self, snapshot: StatusSnapshot, now: float | None = None) -> None:
        for run in snapshot.runs:
            if run.status == "running":
                self._followed.add(run.id)
            if run.id not in self._followed:
                continue
            line = self.cadence.run_line(run, now)
            if line is not None:
                self.write(line)
        counts = snapshot.counts()
        finished = counts["done"] + counts["failed"]
        fraction = finished / len(snapshot.runs) if snapshot.runs else 1.0
        if self.cadence.due("overall", fraction, str(finished), now):
            self.write(overall_line(self.name, snapshot))


class LiveProgress:
    """Rich progress bars: one for the runs of an experiment, one per running run."""

    def __init__(self, console: Any = None) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
        )

        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[phase]}"),
            TextColumn("{task.fields[rate]}"),
            TextColumn("ETA {task.fields[eta]}"),
            console=console,
            transient=False,
        )
        self._overall = self.progress.add_task(
            "runs finished", total=1, phase="", rate="", eta="-"
        )
        self._per_run: dict[int, Any] = {}

    def __enter__(self) -> LiveProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def update(self, snapshot: StatusSnapshot) -> None:
        counts = snapshot.counts()
        finished = counts["done"] + counts["failed"]
        self.progress.update(
            self._overall,
            completed=finished,
            total=max(1, len(snapshot.runs)),
            rate=f"{format_steps(snapshot.throughput)} steps/s",
            eta=format_duration(snapshot.eta_s),
            description="runs finished"
            + (f" ({counts['failed']} failed)" if counts["failed"] else ""),
        )
        for run in snapshot.runs:
            if run.status != "running" and run.id not in self._per_run:
                continue
            if run.id not in self._per_run:
                label = f"run {run.id} {run.algorithm} {run.noise} seed {run.seed}"
                self._per_run[run.id] = self.progress.add_task(
                    label, total=run.total_env_steps, phase="", rate="", eta="-"
                )
            self.progress.update(
                self._per_run[run.id],
                completed=run.shown_env_steps,
                total=run.total_env_steps,
                phase=run.phase_text,
                rate="" if run.steps_per_second is None
                else f"{format_steps(run.steps_per_second)} steps/s",
                eta=format_duration(run.eta_s),
            )
