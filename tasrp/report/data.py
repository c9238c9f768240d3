"""Reading the results database into the report's input frames (docs/reports.md).

Only runs whose status is `done` count as results: the rows of a queued, running or
failed run may be partial, so they are left out of the evaluation, curve and trajectory
frames and listed in `ReportData.unfinished` instead. The database is opened through the
store (`tasrp.store.open_database`), read-only and without migrating it; every query is
`tasrp.store.report_queries`'.

Frames (one row per ...):

- runs (run): `run_id, algorithm, scenario` (training layout distribution), `noise, seed,
  status, git_commit, git_dirty, device_name` (the latest attempt's), `commits, devices`
  (every attempt's, in claim order, `; `-joined; a commit marked ` (dirty)` where that
  attempt had local changes), `wall_time_s, device_time_s` (NaN where not recorded),
  `throughput` (the store's `steps_per_second`), `env_steps_done, total_env_steps,
  num_envs` (from the config), `config_hash, error, experiments` (names,
  comma-separated), `spec_paths` (their grid files), `cell_config` (the config's
  canonical JSON without its seed: runs pooled as the seeds of one cell must share it,
  `check_one_config_per_cell`), `protocol` (the config's `eval.protocol`: `test`, or
  `validation`; configs stored before the field existed are `test`);
- evaluations (run, validation scenario, round): `run_id, algorithm, scenario` (training),
  `noise, seed, eval_scenario, round, instances`, the four paper metrics, the optional
  `time_to_first_capture, captured_share, mean_return, mean_cost`. The table and figure
  builders call the validation scenario `scenario`: `builder_evaluations` renames;
- curves (run, env step, metric): `run_id, algorithm, scenario, noise, seed, env_step,
  metric, value`; points stored as NULL (the job reported NaN) are dropped, and so is the
  lambda_c curve of a learner without a multiplier (recorded as 0 throughout);
- trajectories: one `TrajectoryRecord` per readable `trajectory` artifact (an `.npz`),
  with the `LayoutView` / `TrajectoryView` of Figures 7 and 8.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tasrp.config import FIELDS_OMITTED_AT_DEFAULT, TEST_PROTOCOL, VALIDATION_SCENARIOS
from tasrp.env.params import EnvParams
from tasrp.report import paper_values as pv
from tasrp.report.figures import LayoutView, TrajectoryView
from tasrp.report.table_types import ATTEMPT_LIST_SEPARATOR
from tasrp.store import report_queries as queries
from tasrp.store.database import Database, open_database
from tasrp.trajectory import Trajectory, TrajectoryFileError, load_trajectory

RUN_FRAME_COLUMNS = (
    "run_id", "algorithm", "scenario", "noise", "seed", "status", "git_commit", "git_dirty",
    "device_name", "commits", "devices", "wall_time_s", "device_time_s", "throughput",
    "env_steps_done", "total_env_steps",
    "num_envs", "config_hash", "error", "experiments", "spec_paths", "cell_config", "protocol",
)
EVALUATION_METRICS = (
    "success_rate", "obstacle_crash_rate", "boundary_crash_rate", "inter_uav_collisions",
    "time_to_first_capture", "captured_share", "mean_return", "mean_cost",
)
EVALUATION_FRAME_COLUMNS = (
    "run_id", "algorithm", "scenario", "noise", "seed", "eval_scenario", "round", "instances",
    *EVALUATION_METRICS,
)
CURVE_FRAME_COLUMNS = (
    "run_id", "algorithm", "scenario", "noise", "seed", "env_step", "metric", "value",
)


class RunSelectionError(ValueError):
    """The runs asked for cannot be reported: an unknown experiment, or runs that a table
    would pool as the seeds of one cell while their configs differ beyond the seed."""


@dataclass(frozen=True)
class TrajectoryRecord:
    """One recorded evaluation episode of a finished run (Figures 7 and 8)."""

    run_id: int
    algorithm: str
    scenario: str  # training layout distribution
    noise: str
    seed: int
    eval_scenario: str
    path: Path
    layout: LayoutView
    trajectory: TrajectoryView
    outcome: str | None = None  # obstacle, boundary, collision, truncated (if recorded)
    captured: bool | None = None

    def describe(self) -> str:
        """e.g. 'run 3 (tasrp, seed 0; truncated, captured)'."""
        details = [f"{self.algorithm}, seed {self.seed}"]
        outcome = [o for o in (self.outcome, {True: "captured", False: "not captured"}.get(
            self.captured)) if o]
        if outcome:
            details.append(", ".join(outcome))
        return f"run {self.run_id} ({'; '.join(details)})"


@dataclass(frozen=True)
class ReportData:
    """Everything a report is built from, read from one database."""

    database: str  # the URL, password redacted
    runs: pd.DataFrame  # every run, any status
    evaluations: pd.DataFrame  # done runs only
    curves: pd.DataFrame  # done runs only
    trajectories: tuple[TrajectoryRecord, ...]
    trajectory_problems: tuple[str, ...]  # artifacts of done runs that could not be read

    @property
    def done_runs(self) -> pd.DataFrame:
        return self.runs[self.runs["status"] == queries.DONE]

    @property
    def unfinished(self) -> pd.DataFrame:
        """Runs that are not results (queued, running, failed)."""
        return self.runs[self.runs["status"] != queries.DONE]

    def for_training_scenario(self, training_scenario: str) -> ReportData:
        """The same data restricted to runs trained on `training_scenario` (every status)."""
        return self._restricted(self.runs["scenario"] == training_scenario)

    def for_protocol(self, protocol: str) -> ReportData:
        """The same data restricted to runs evaluated on `protocol` (every status): the
        paper's tables and figures read `test` runs only, the calibration `validation`."""
        return self._restricted(self.runs["protocol"] == protocol)

    def for_experiments(self, names: Sequence[str]) -> ReportData:
        """The same data restricted to the runs of the experiments (grids) `names`."""
        present = sorted({n for text in self.runs["experiments"] for n in _names(text)})
        unknown = [n for n in names if n not in present]
        if unknown:
            raise RunSelectionError(
                f"no experiment {', '.join(repr(n) for n in unknown)} in the database; "
                f"it holds: {', '.join(present) or 'none'}"
            )
        wanted = set(names)
        return self._restricted(self.runs["experiments"].map(lambda t: bool(wanted & _names(t))))

    def _restricted(self, mask: pd.Series) -> ReportData:
        keep = set(self.runs.loc[mask, "run_id"])
        return replace(
            self,
            runs=self.runs[self.runs["run_id"].isin(keep)],
            evaluations=self.evaluations[self.evaluations["run_id"].isin(keep)],
            curves=self.curves[self.curves["run_id"].isin(keep)],
            trajectories=tuple(t for t in self.trajectories if t.run_id in keep),
        )


# --------------------------------------------------------------------------- reading


def open_results(db_url: str) -> Database:
    """Open an existing database for reading: no file is created and no schema migrated.

    Raises `tasrp.store.DatabaseMissingError` for a missing SQLite file and
    `tasrp.store.SchemaError` for a schema this tasrp cannot read.
    """
    return open_database(db_url, upgrade=False, must_exist=True)


def load_report_data(db_url: str, artifact_root: str | Path | None = None) -> ReportData:
    """Read every frame from the database at `db_url` (a SQLAlchemy URL or SQLite path).

    Relative artifact paths are resolved against `artifact_root` (default: the current
    directory, i.e. the project root `tasrp` runs from); the store records absolute ones.
    """
    database = open_results(db_url)
    try:
        runs = read_runs(database)
        evaluations = read_evaluations(database)
        curves = read_curves(database)
        trajectories, problems = read_trajectories(database, runs, artifact_root)
    finally:
        database.close()
    return ReportData(database.url, runs, evaluations, curves, trajectories, problems)


def read_runs(db: Database) -> pd.DataFrame:
    """Every run with its status and provenance: `[runs, RUN_FRAME_COLUMNS]`, by run id."""
    runs, members, attempts = queries.runs_with_provenance(db)
    commits: dict[int, list[str | None]] = {}
    devices: dict[int, list[str | None]] = {}
    for run_id, commit, dirty, device in attempts:
        commits.setdefault(run_id, []).append(_commit_label(commit, dirty))
        devices.setdefault(run_id, []).append(device)
    names: dict[int, list[str]] = {}
    specs: dict[int, list[str]] = {}
    for run_id, name, spec_path in members:
        names.setdefault(run_id, []).append(name)
        specs.setdefault(run_id, []).append(spec_path)
    configs = {run.id: json.loads(run.config_json) for run in runs}
    rows = [
        {
            "run_id": run.id,
            "algorithm": run.algorithm,
            "scenario": run.scenario,
            "noise": run.noise,
            "seed": run.seed,
            "status": run.status,
            "git_commit": run.git_commit,
            "git_dirty": run.git_dirty,
            "device_name": run.device_name,
            # The run row's own (latest) values close the lists: runs claimed before
            # schema 0003 have no attempt rows, or fewer than their attempts.
            "commits": _joined(
                [*commits.get(run.id, []), _commit_label(run.git_commit, run.git_dirty)]
            ),
            "devices": _joined([*devices.get(run.id, []), run.device_name]),
            "wall_time_s": float(run.wall_time_s),
            "device_time_s": np.nan if run.device_time_s is None else run.device_time_s,
            "throughput": np.nan if run.steps_per_second is None else run.steps_per_second,
            "env_steps_done": int(run.env_steps_done),
            "total_env_steps": int(run.total_env_steps),
            "num_envs": configs[run.id].get("train", {}).get("num_envs"),
            "config_hash": run.config_hash,
            "error": run.error,
            "experiments": ", ".join(names.get(run.id, [])),
            "spec_paths": ", ".join(dict.fromkeys(specs.get(run.id, []))),
            "cell_config": _without_seed(configs[run.id]),
            "protocol": configs[run.id].get("eval", {}).get("protocol", TEST_PROTOCOL),
        }
        for run in runs
    ]
    return pd.DataFrame(rows, columns=list(RUN_FRAME_COLUMNS))


def _commit_label(commit: str | None, dirty: bool | None) -> str | None:
    return None if commit is None else f"{commit} (dirty)" if dirty else commit


def _joined(values: Sequence[str | None]) -> str | None:
    """Distinct non-empty values in first-seen order, `; `-joined (None when none)."""
    kept = list(dict.fromkeys(v for v in values if v))
    return ATTEMPT_LIST_SEPARATOR.join(kept) if kept else None


def read_evaluations(db: Database) -> pd.DataFrame:
    """Evaluation rounds of done runs joined with the run's identity:
    `[rounds, EVALUATION_FRAME_COLUMNS]`, ordered by run, validation scenario, round."""
    rows = queries.done_evaluations(db, EVALUATION_METRICS)
    frame = pd.DataFrame(rows, columns=list(EVALUATION_FRAME_COLUMNS))
    # None (undefined, e.g. no capture in a round) becomes NaN so that means skip it.
    optional = [c for c in EVALUATION_METRICS if c != "inter_uav_collisions"]
    frame[optional] = frame[optional].astype(float)
    return frame


def read_curves(db: Database) -> pd.DataFrame:
    """Training-curve points of done runs: `[points, CURVE_FRAME_COLUMNS]`; NULL values
    (NaN reported by the job, e.g. a window without finished episodes) are dropped, and so
    is lambda_c outside pv.LAGRANGIAN_ALGORITHMS."""
    frame = pd.DataFrame(queries.done_curves(db), columns=list(CURVE_FRAME_COLUMNS))
    frame["value"] = frame["value"].astype(float)
    # Every learner records lambda_c; without a multiplier it is a constant 0, not read.
    no_multiplier = ~frame["algorithm"].isin(pv.LAGRANGIAN_ALGORITHMS)
    return frame[~((frame["metric"] == "lambda_c") & no_multiplier)].reset_index(drop=True)


def read_trajectories(
    db: Database, runs: pd.DataFrame, artifact_root: str | Path | None = None
) -> tuple[tuple[TrajectoryRecord, ...], tuple[str, ...]]:
    """Load the `trajectory` artifacts of done runs.

    Returns (records, problems): an artifact that is missing on disk, differs from its
    recorded sha256, or lacks arrays is not drawn; its problem names the run and path.
    """
    root = Path.cwd() if artifact_root is None else Path(artifact_root)
    artifacts = queries.done_trajectory_artifacts(db)
    by_id = runs.set_index("run_id")
    records, problems = [], []
    for run_id, stored_path, sha256, config_json in artifacts:
        path = Path(stored_path)
        path = path if path.is_absolute() else root / path
        run = by_id.loc[run_id]
        try:
            episode = load_trajectory(path, sha256)
        except TrajectoryFileError as err:
            problems.append(f"run {run_id}: {err}")
            continue
        records.append(
            _trajectory_record(run_id, run, path, episode, arena_from_config(config_json))
        )
    return tuple(records), tuple(problems)


def arena_from_config(config_json: str) -> tuple[float, float]:
    """(arena radius, arena height z_max) in m from a run's stored config JSON (the
    fallback for trajectory files that do not record them)."""
    env = json.loads(config_json).get("env", {})
    defaults = EnvParams()
    return (
        float(env.get("arena_radius", defaults.arena_radius)),
        float(env.get("z_max", defaults.z_max)),
    )


def _trajectory_record(
    run_id: int, run: pd.Series, path: Path, episode: Trajectory, arena: tuple[float, float]
) -> TrajectoryRecord:
    # The file's own arena size (the env that recorded it) wins over the stored config's.
    radius = arena[0] if episode.arena_radius is None else episode.arena_radius
    height = arena[1] if episode.arena_height is None else episode.arena_height
    scenario = episode.scenario
    layout = LayoutView(
        scenario=scenario,
        obstacles=episode.obstacles,
        arena_radius=radius,
        uav_starts=episode.uav_pos[0],
        target_start=episode.target_pos[0],
    )
    trajectory = TrajectoryView(
        scenario=scenario,
        obstacles=episode.obstacles,
        arena_radius=radius,
        arena_height=height,
        uav_trajectories=np.swapaxes(episode.uav_pos, 0, 1),
        target_trajectory=episode.target_pos,
    )
    return TrajectoryRecord(
        run_id=int(run_id),
        algorithm=run["algorithm"],
        scenario=run["scenario"],
        noise=run["noise"],
        seed=int(run["seed"]),
        eval_scenario=scenario,
        path=path,
        layout=layout,
        trajectory=trajectory,
        outcome=episode.outcome,
        captured=episode.captured,
    )


# --------------------------------------------------------------------------- builder frames


def builder_evaluations(evaluations: pd.DataFrame) -> pd.DataFrame:
    """The evaluation frame in the builders' convention: `scenario` is the validation
    scenario, the training distribution moves to `train_scenario`."""
    return evaluations.rename(columns={"scenario": "train_scenario"}).rename(
        columns={"eval_scenario": "scenario"}
    )


def _names(experiments: str) -> set[str]:
    """The names of a runs-frame `experiments` cell (grid names hold no commas)."""
    return {n for n in experiments.split(", ") if n}


def _without_seed(config: dict[str, Any]) -> str:
    rest = {key: value for key, value in config.items() if key != "seed"}
    return json.dumps(rest, sort_keys=True, separators=(",", ":"))


def _flat(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def check_one_config_per_cell(runs: pd.DataFrame) -> None:
    """Refuse done runs that the tables would pool as the seeds of one cell (algorithm,
    training scenario, noise, evaluation protocol) while their configs differ beyond the
    seed: say which settings differ and in which experiments the runs are, so
    `--experiment` can choose. Runs of different protocols never share a table."""
    done = runs[runs["status"] == queries.DONE]
    problems = []
    cells = done.groupby(["algorithm", "scenario", "noise", "protocol"])
    for (algorithm, scenario, noise, _), cell in cells:
        if cell["cell_config"].nunique() < 2:
            continue
        omitted = {f"{s}.{n}": value for (s, n), value in FIELDS_OMITTED_AT_DEFAULT.items()}
        configs = [{**omitted, **_flat(json.loads(c))} for c in cell["cell_config"]]
        keys = sorted(set().union(*configs))
        differ = [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1]
        shown = "; ".join(
            f"{k}: {', '.join(dict.fromkeys(repr(c.get(k)) for c in configs))}" for k in differ[:4]
        )
        runs_text = ", ".join(
            f"run {r.run_id} ({r.experiments or 'no grid'})" for r in cell.itertuples()
        )
        problems.append(f"{algorithm}/{scenario}/{noise}: {runs_text} differ in {shown}")
    if problems:
        raise RunSelectionError(
            "runs that differ beyond their seed would be pooled as one cell; choose the grids "
            "with --experiment: " + " | ".join(problems)
        )


def select_runs(data: ReportData, experiments: Sequence[str] = ()) -> ReportData:
    """`data` restricted to `experiments` (all runs when empty), refused when it would pool
    runs of different configs (`check_one_config_per_cell`)."""
    chosen = data.for_experiments(experiments) if experiments else data
    check_one_config_per_cell(chosen.runs)
    return chosen


def training_scenarios(runs: pd.DataFrame) -> list[str]:
    """The training layout distributions of the done runs, sorted."""
    return sorted(runs.loc[runs["status"] == queries.DONE, "scenario"].unique())


def pick_trajectories(
    records: Sequence[TrajectoryRecord],
    preference: Sequence[str],
    noise: str = "clean",
) -> dict[str, TrajectoryRecord]:
    """One record per validation scenario: the first algorithm of `preference` that has
    one, then the lowest seed, run id and path (a deterministic choice)."""
    rank = {algorithm: index for index, algorithm in enumerate(preference)}
    chosen: dict[str, TrajectoryRecord] = {}
    candidates = sorted(
        (r for r in records if r.noise == noise and r.algorithm in rank),
        key=lambda r: (rank[r.algorithm], r.seed, r.run_id, str(r.path)),
    )
    for record in candidates:
        chosen.setdefault(record.eval_scenario, record)
    return {s: chosen[s] for s in VALIDATION_SCENARIOS if s in chosen}
