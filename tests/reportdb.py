"""DATABASE FIXTURE for the report and gate tests.

Every row below is inserted through the store's own API (enqueue_grid, claim_batch,
record_provenance, report_progress, write_curves, write_evaluations, write_artifact,
complete_run, fail_run). The numbers are generated here from a fixed seed to exercise
reading and rendering; NONE of them is an experimental result.

Runs (training layouts `mixed` unless added otherwise):

| experiment | algorithm | noise | seeds | status | evaluated on |
|---|---|---|---|---|---|
| fixture-main | tasrp | clean | 0, 1 | done | random, blocking, gate |
| fixture-main | mappo | clean | 0, 1 | done | random, blocking (never gate) |
| fixture-noise | tasrp | noisy | 0 | done | random, blocking, gate |
| fixture-ablation | tasrp-no-cost | clean | 0 | done | random, blocking, gate |
| fixture-pending | happo | clean | 0 | queued (partial rows written) | random |
| fixture-pending | hatrpo | clean | 0 | failed (partial rows written) | random |

mappo seed 1 first has an attempt on another device and commit (`EARLIER_ATTEMPT`),
released after 30 s, as a run trained over two device commands on two cards.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from dbfixtures import claim_one
from sqlalchemy import select

from tasrp.contract import EvaluationRow
from tasrp.platform.grid import parse_grid
from tasrp.platform.queue import (
    complete_run,
    enqueue_grid,
    fail_run,
    record_provenance,
    release_run,
    report_progress,
)
from tasrp.platform.results import write_artifact, write_curves, write_evaluations
from tasrp.store.database import Database, open_database
from tasrp.store.schema import Run

ALL_SCENARIOS = ("random", "blocking", "gate")
ROUNDS = 3
INSTANCES = 8
CURVE_STEPS = (384, 768, 1152)
CURVE_METRICS = ("success_rate", "obstacle_crash_rate", "boundary_crash_rate", "collision_rate")
FAILURE_TEXT = "RuntimeError: fixture job exploded"

# name, algorithms, noise, seeds
GRIDS = (
    ("fixture-main", "[tasrp, mappo]", "[clean]", "[0, 1]"),
    ("fixture-noise", "[tasrp]", "[noisy]", "[0]"),
    ("fixture-ablation", "[tasrp-no-cost]", "[clean]", "[0]"),
    ("fixture-pending", "[happo, hatrpo]", "[clean]", "[0]"),
)
# (algorithm, noise, seed) -> git commit, dirty, device
PROVENANCE = {
    ("tasrp", "clean", 0): ("fixturecommit0", False, "fixture-cpu x1"),
    ("tasrp", "clean", 1): ("fixturecommit0", False, "fixture-cpu x1"),
    ("mappo", "clean", 0): ("fixturecommit1", True, "fixture-gpu x1"),
    ("mappo", "clean", 1): ("fixturecommit1", False, "fixture-gpu x1"),
}
DEFAULT_PROVENANCE = ("fixturecommit0", False, "fixture-cpu x1")
# (algorithm, noise, seed) -> (commit, device, wall time) of an attempt released first
EARLIER_ATTEMPT = {("mappo", "clean", 1): ("fixturecommit2", "fixture-h200 x1", 30.0)}


def grid_text(
    name: str, algorithms: str, noise: str, seeds: str, scenario: str = "mixed", num_envs: int = 16
) -> str:
    return f"""
name: {name}
base: {{train: {{num_envs: {num_envs}, hidden_sizes: [32, 32]}}}}
grid: {{algorithm: {algorithms}, scenario: [{scenario}], noise: {noise}, seed: {seeds}}}
eval: {{rounds: {ROUNDS}, instances: {INSTANCES}}}
budget: {{total_env_steps: 1152}}
max_attempts: 2
"""


@dataclass
class FixtureDatabase:
    """The fixture's database file and what was inserted, for the tests to compare with."""

    path: Path
    run_ids: dict[tuple[str, str, int], int] = field(default_factory=dict)  # (alg, noise, seed)
    evaluations: dict[int, list[EvaluationRow]] = field(default_factory=dict)
    curves: dict[int, list[tuple[int, str, float]]] = field(default_factory=dict)
    trajectories: dict[int, dict[str, Path]] = field(default_factory=dict)
    wall_time_s: dict[int, float] = field(default_factory=dict)
    throughput: dict[int, float] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return str(self.path)

    def run_id(self, algorithm: str, noise: str = "clean", seed: int = 0) -> int:
        return self.run_ids[(algorithm, noise, seed)]


def _rounds(
    rng: np.random.Generator, scenarios: tuple[str, ...], success_shift: float
) -> list[EvaluationRow]:
    """Rates as multiples of 1 / INSTANCES, as a real round of INSTANCES episodes gives."""
    rows = []
    for scenario in scenarios:
        for index in range(ROUNDS):
            successes = int(rng.integers(2, INSTANCES + 1))
            success = min(max(successes / INSTANCES - success_shift, 0.0), 1.0)
            rows.append(
                EvaluationRow(
                    scenario=scenario,
                    round=index,
                    instances=INSTANCES,
                    success_rate=success,
                    obstacle_crash_rate=int(rng.integers(0, 4)) / INSTANCES,
                    boundary_crash_rate=int(rng.integers(0, 2)) / INSTANCES,
                    inter_uav_collisions=int(rng.integers(0, 3)),
                    # Round 0 of each scenario saw no capture: time to capture undefined.
                    time_to_first_capture=None if index == 0 else float(rng.uniform(1.0, 9.0)),
                    captured_share=float(rng.uniform(0.0, 0.5)),
                    mean_return=float(rng.normal(10.0, 2.0)),
                    mean_cost=float(rng.uniform(0.0, 0.3)),
                )
            )
    return rows


def _curve_points(rng: np.random.Generator) -> list[tuple[int, str, float]]:
    points = [
        (step, metric, float(rng.uniform(0.0, 1.0)))
        for metric in CURVE_METRICS
        for step in CURVE_STEPS
    ]
    points.append((CURVE_STEPS[0], "mean_length", float("nan")))  # stored as NULL
    return points


def write_trajectory(
    path: Path,
    scenario: str,
    rng: np.random.Generator,
    steps: int = 12,
    recorded: dict[str, object] | None = None,
) -> Path:
    """An episode file with the evaluation's arrays: uav [T, 2, 3], target [T, 3],
    obstacles [5, 5] (x, y, radius, height, active), scenario; `recorded` adds the
    evaluation's optional entries (format, arena_radius, arena_height, outcome, ...)."""
    uav = np.cumsum(rng.normal(0.0, 0.05, size=(steps, 2, 3)), axis=0) + [[-1.0, -1.0, 1.0],
                                                                          [-0.6, -1.2, 1.2]]
    target = np.cumsum(rng.normal(0.0, 0.05, size=(steps, 3)), axis=0) + [1.2, 1.2, 1.8]
    obstacles = np.array(
        [[0.0, 0.0, 0.3, 2.8, 1.0], [1.0, -1.0, 0.25, 2.8, 1.0], [-1.5, 1.0, 0.3, 2.8, 1.0],
         [1.5, 1.5, 0.22, 2.8, 1.0], [0.0, 0.0, 0.0, 2.8, 0.0]]
    )
    extra = {key: np.asarray(value) for key, value in (recorded or {}).items()}
    np.savez(path, uav=uav, target=target, obstacles=obstacles, scenario=np.array(scenario),
             **extra)
    return path


# What tasrp seed 0's files record besides the arrays (as the evaluation writes them).
RECORDED = {"format": "tasrp-trajectory-v1", "arena_radius": 3.0, "arena_height": 3.0,
            "outcome": "truncated", "captured": True, "action_dt": 0.02}


def _stored_runs(db: Database) -> dict[tuple[str, str, int], int]:
    with db.session(write=False) as session:
        rows = session.execute(select(Run.id, Run.algorithm, Run.noise, Run.seed)).all()
    return {(a, n, s): i for i, a, n, s in rows}


def _execute(
    db: Database,
    fixture: FixtureDatabase,
    run_id: int,
    key: tuple[str, str, int],
    scenarios: tuple[str, ...],
    rng: np.random.Generator,
    success_shift: float,
) -> object:
    """Claim one run and write its results, as a job would; returns the lease."""
    lease = claim_one(db, "fixture-worker", run_id=run_id)
    commit, dirty, device = PROVENANCE.get(key, DEFAULT_PROVENANCE)
    record_provenance(
        db, lease,
        {"git_commit": commit, "git_dirty": dirty, "device_name": device, "device_kind": "cpu",
         "python_version": "3.11.0", "package_versions": {"tasrp": "0.1.0"}},
    )
    throughput = float(1000 + 100 * run_id)
    report_progress(db, lease, 1152, 1152, throughput)
    curves = _curve_points(rng)
    write_curves(db, lease, curves)
    evaluations = _rounds(rng, scenarios, success_shift if key[0] == "tasrp" else 0.0)
    write_evaluations(db, lease, evaluations)
    fixture.curves[run_id] = curves
    fixture.evaluations[run_id] = evaluations
    fixture.throughput[run_id] = throughput
    return lease


def build_fixture_database(
    path: Path, artifact_dir: Path, success_shift: float = 0.0, seed: int = 20261214
) -> FixtureDatabase:
    """Create the fixture database at `path` (trajectory files under `artifact_dir`).

    `success_shift` lowers every tasrp success rate by that much (clipped at 0): a planted
    regression for the gate tests.
    """
    rng = np.random.default_rng(seed)
    artifact_dir.mkdir(parents=True, exist_ok=True)
    fixture = FixtureDatabase(path=path)
    db = open_database(path)
    try:
        for name, algorithms, noise, seeds in GRIDS:
            enqueue_grid(db, parse_grid(grid_text(name, algorithms, noise, seeds), f"{name}.yaml"))
        fixture.run_ids = _stored_runs(db)
        for key, run_id in sorted(fixture.run_ids.items(), key=lambda kv: kv[1]):
            algorithm, noise, run_seed = key
            scenarios = ("random", "blocking") if algorithm == "mappo" else ALL_SCENARIOS
            if algorithm in ("happo", "hatrpo"):
                scenarios = ("random",)
            earlier_wall = _earlier_attempt(db, run_id, key)
            lease = _execute(db, fixture, run_id, key, scenarios, rng, success_shift)
            if algorithm == "happo":  # partial results of an attempt that was given back
                release_run(db, lease, wall_time_s=5.0)
                continue
            if algorithm == "hatrpo":
                fail_run(db, lease, FAILURE_TEXT, wall_time_s=7.0, permanent=True)
                continue
            fixture.trajectories[run_id] = _trajectories(db, lease, key, artifact_dir, rng)
            wall = 600.0 + 60.0 * run_id
            complete_run(db, lease, wall_time_s=wall)
            fixture.wall_time_s[run_id] = wall + earlier_wall
    finally:
        db.close()
    return fixture


def _earlier_attempt(db: Database, run_id: int, key: tuple[str, str, int]) -> float:
    """Claim, record provenance and release the run once if `EARLIER_ATTEMPT` names it;
    returns the wall time that attempt spent (0 when none)."""
    if key not in EARLIER_ATTEMPT:
        return 0.0
    commit, device, wall = EARLIER_ATTEMPT[key]
    lease = claim_one(db, "fixture-worker-h200", run_id=run_id)
    record_provenance(db, lease, {"git_commit": commit, "git_dirty": False,
                                  "device_name": device, "device_kind": "gpu"})
    release_run(db, lease, wall_time_s=wall)
    return wall


def _trajectories(
    db: Database, lease: object, key: tuple[str, str, int], folder: Path,
    rng: np.random.Generator,
) -> dict[str, Path]:
    """tasrp seed 0 (clean) records one episode per scenario; mappo seed 0 one on random;
    mappo seed 1 records one on gate whose file is deleted afterwards (a stale artifact)."""
    algorithm, noise, seed = key
    wanted = {
        ("tasrp", "clean", 0): ALL_SCENARIOS,
        ("mappo", "clean", 0): ("random",),
        ("mappo", "clean", 1): ("gate",),
    }.get(key, ())
    written = {}
    for scenario in wanted:
        # tasrp's files carry the evaluation's optional entries; mappo's only the arrays.
        recorded = RECORDED if algorithm == "tasrp" else None
        path = write_trajectory(folder / f"{algorithm}-{noise}-{seed}-{scenario}.npz", scenario,
                                rng, recorded=recorded)
        write_artifact(db, lease, "trajectory", path)
        written[scenario] = path
    if key == ("mappo", "clean", 1):
        written.pop("gate").unlink()
    return written


def add_done_run(
    fixture: FixtureDatabase, name: str, algorithm: str, scenario: str, num_envs: int = 16
) -> int:
    """Queue and finish one more clean seed-0 run trained on `scenario` (store API), in the
    grid `name`; a `num_envs` other than the fixture's 16 makes it differ beyond its seed."""
    db = open_database(fixture.path)
    rng = np.random.default_rng(7)
    try:
        grid = grid_text(name, f"[{algorithm}]", "[clean]", "[0]", scenario, num_envs)
        enqueue_grid(db, parse_grid(grid, name))
        with db.session(write=False) as session:
            run_id = session.scalar(  # the newest: the one just queued
                select(Run.id)
                .where(Run.algorithm == algorithm, Run.scenario == scenario)
                .order_by(Run.id.desc())
                .limit(1)
            )
        lease = _execute(db, fixture, run_id, (algorithm, "clean", 0), ALL_SCENARIOS, rng, 0.0)
        complete_run(db, lease, wall_time_s=100.0)
    finally:
        db.close()
    return run_id


def parse_markdown_table(text: str) -> list[dict[str, str]]:
    """The pipe table of a report's Markdown as dicts keyed by header."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    header = [cell.strip() for cell in lines[0].strip("|").split(" | ")]
    assert set(lines[1]) <= {"|", "-"}
    rows = []
    for line in lines[2:]:
        cells = [cell.strip() for cell in line[1:-1].split(" | ")]
        assert len(cells) == len(header), line
        rows.append(dict(zip(header, cells, strict=True)))
    return rows
