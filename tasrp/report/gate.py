"""The CI metric gate: evaluation metrics compared against a versioned baseline (pure logic).

A baseline (JSON, schema 1; docs/reports.md) holds, per key (algorithm, training scenario,
noise, validation scenario), the metric values of a reference database and, per metric,
a direction and the largest regression allowed. The current value of a key is the mean
over rounds of each run, then the mean over its runs (training seeds), so every seed
weighs the same; for `inter_uav_collisions` that is the mean count per round.

A metric regresses when it moved in the bad direction by more than `max_regression`
(higher_is_better: baseline - current; lower_is_better: current - baseline). A baseline
key with no evaluation in the current data is `missing`, which fails the gate too.
Nothing here reads files or databases: `tasrp.report.cli` does the I/O.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

SCHEMA_VERSION = 1
DIRECTIONS = ("higher_is_better", "lower_is_better")
KEY_FIELDS = ("algorithm", "scenario", "noise", "eval_scenario")
GATE_METRICS = (
    "success_rate", "obstacle_crash_rate", "boundary_crash_rate", "inter_uav_collisions",
    "time_to_first_capture", "captured_share", "mean_return", "mean_cost",
)
# Defaults for a new baseline, sized for the smoke grid (2 rounds x 8 instances = 16
# episodes per key): 0.125 is two episodes of 16 changing outcome; one collision per round.
DEFAULT_TOLERANCES: dict[str, dict[str, Any]] = {
    "success_rate": {"direction": "higher_is_better", "max_regression": 0.125},
    "obstacle_crash_rate": {"direction": "lower_is_better", "max_regression": 0.125},
    "boundary_crash_rate": {"direction": "lower_is_better", "max_regression": 0.125},
    "inter_uav_collisions": {"direction": "lower_is_better", "max_regression": 1.0},
}
# Slack for float rounding in the averaging; far below any meaningful tolerance.
COMPARISON_SLACK = 1e-9
PASS, FAIL, MISSING = "pass", "fail", "missing"
EXIT_OK, EXIT_REGRESSION, EXIT_BAD_INPUT = 0, 1, 2

Key = tuple[str, str, str, str]


class BaselineError(ValueError):
    """A baseline file that cannot be used (structure, types, values)."""


@dataclass(frozen=True)
class Tolerance:
    direction: str
    max_regression: float

    def regression(self, baseline: float, current: float) -> float:
        """How far `current` moved in the bad direction from `baseline` (negative: better)."""
        return baseline - current if self.direction == "higher_is_better" else current - baseline

    def bound(self, baseline: float) -> float:
        """The worst current value that still passes."""
        if self.direction == "higher_is_better":
            return baseline - self.max_regression
        return baseline + self.max_regression


@dataclass(frozen=True)
class BaselineEntry:
    key: Key
    metrics: dict[str, float]


@dataclass(frozen=True)
class Baseline:
    schema: int
    grid: str
    created: str
    commit: str | None
    tolerances: dict[str, Tolerance]
    entries: tuple[BaselineEntry, ...]

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (entries sorted by key, metrics by name)."""
        return {
            "schema": self.schema,
            "grid": self.grid,
            "created": self.created,
            "commit": self.commit,
            "tolerances": {
                metric: {"direction": t.direction, "max_regression": t.max_regression}
                for metric, t in sorted(self.tolerances.items())
            },
            "entries": [
                {
                    **dict(zip(KEY_FIELDS, entry.key, strict=True)),
                    "metrics": dict(sorted(entry.metrics.items())),
                }
                for entry in sorted(self.entries, key=lambda e: e.key)
            ],
        }


@dataclass(frozen=True)
class Comparison:
    """One compared metric of one key."""

    key: Key
    metric: str
    baseline: float
    current: float  # NaN when missing
    tolerance: Tolerance
    status: str  # pass, fail, missing
    note: str = ""

    @property
    def delta(self) -> float:
        return self.current - self.baseline

    @property
    def allowed(self) -> str:
        sign = ">=" if self.tolerance.direction == "higher_is_better" else "<="
        return f"{sign} {self.tolerance.bound(self.baseline):.4g}"


def format_key(key: Key) -> str:
    return " ".join(f"{name}={value}" for name, value in zip(KEY_FIELDS, key, strict=True))


# --------------------------------------------------------------------------- parsing


def _finite_number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise BaselineError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise BaselineError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise BaselineError(f"{where}: expected an object, got {type(value).__name__}")
    return value


def _parse_tolerances(raw: Any) -> dict[str, Tolerance]:
    raw = _mapping(raw, "tolerances")
    if not raw:
        raise BaselineError("tolerances: at least one metric is needed")
    tolerances = {}
    for metric, spec in raw.items():
        where = f"tolerances.{metric}"
        if metric not in GATE_METRICS:
            raise BaselineError(f"{where}: unknown metric; allowed: {list(GATE_METRICS)}")
        spec = _mapping(spec, where)
        extra = sorted(set(spec) - {"direction", "max_regression"})
        if extra or "direction" not in spec or "max_regression" not in spec:
            raise BaselineError(
                f"{where}: expected exactly the keys direction, max_regression; got {sorted(spec)}"
            )
        if spec["direction"] not in DIRECTIONS:
            raise BaselineError(
                f"{where}.direction: got {spec['direction']!r}; allowed: {list(DIRECTIONS)}"
            )
        limit = _finite_number(spec["max_regression"], f"{where}.max_regression")
        if limit < 0:
            raise BaselineError(f"{where}.max_regression: must be >= 0, got {limit}")
        tolerances[metric] = Tolerance(spec["direction"], limit)
    return tolerances


def _parse_entry(raw: Any, index: int, tolerances: Mapping[str, Tolerance]) -> BaselineEntry:
    where = f"entries[{index}]"
    raw = _mapping(raw, where)
    expected = {*KEY_FIELDS, "metrics"}
    if set(raw) != expected:
        raise BaselineError(f"{where}: expected the keys {sorted(expected)}; got {sorted(raw)}")
    for field in KEY_FIELDS:
        if not isinstance(raw[field], str) or not raw[field]:
            raise BaselineError(f"{where}.{field}: expected a non-empty string, got {raw[field]!r}")
    metrics = _mapping(raw["metrics"], f"{where}.metrics")
    if not metrics:
        raise BaselineError(f"{where}.metrics: at least one metric is needed")
    untolerated = sorted(set(metrics) - set(tolerances))
    if untolerated:
        raise BaselineError(
            f"{where}.metrics: {untolerated} have no entry in tolerances "
            f"(which has {sorted(tolerances)})"
        )
    values = {m: _finite_number(v, f"{where}.metrics.{m}") for m, v in metrics.items()}
    key = tuple(raw[field] for field in KEY_FIELDS)
    return BaselineEntry(key=key, metrics=values)  # type: ignore[arg-type]


def parse_baseline(data: Any) -> Baseline:
    """Validate a baseline's JSON value; raises BaselineError naming the offending key."""
    data = _mapping(data, "baseline")
    expected = {"schema", "grid", "created", "commit", "tolerances", "entries"}
    absent, extra = sorted(expected - set(data)), sorted(set(data) - expected)
    if absent or extra:
        raise BaselineError(f"baseline: missing keys {absent}, unknown keys {extra}")
    if data["schema"] != SCHEMA_VERSION or isinstance(data["schema"], bool):
        raise BaselineError(f"schema: got {data['schema']!r}; this tasrp reads {SCHEMA_VERSION}")
    for field in ("grid", "created"):
        if not isinstance(data[field], str):
            raise BaselineError(f"{field}: expected a string, got {data[field]!r}")
    if data["commit"] is not None and not isinstance(data["commit"], str):
        raise BaselineError(f"commit: expected a string or null, got {data['commit']!r}")
    tolerances = _parse_tolerances(data["tolerances"])
    if not isinstance(data["entries"], list) or not data["entries"]:
        raise BaselineError("entries: expected a non-empty list")
    entries = tuple(_parse_entry(raw, i, tolerances) for i, raw in enumerate(data["entries"]))
    seen: set[Key] = set()
    for entry in entries:
        if entry.key in seen:
            raise BaselineError(f"entries: the key {format_key(entry.key)} appears twice")
        seen.add(entry.key)
    return Baseline(
        schema=SCHEMA_VERSION,
        grid=data["grid"],
        created=data["created"],
        commit=data["commit"],
        tolerances=tolerances,
        entries=entries,
    )


# --------------------------------------------------------------------------- current values


def current_metrics(evaluations: pd.DataFrame, metrics: Sequence[str]) -> pd.DataFrame:
    """Per key: each metric's mean over rounds per run, then over runs.

    `evaluations`: rounds of done runs, columns `run_id, round`, KEY_FIELDS and `metrics`.
    Returns one row per key: KEY_FIELDS, `n_runs`, and one column per metric (NaN where
    the metric was never recorded for the key).
    """
    absent = [c for c in ("run_id", *KEY_FIELDS, *metrics) if c not in evaluations.columns]
    if absent:
        raise ValueError(f"evaluation frame lacks columns {absent}")
    keys = list(KEY_FIELDS)
    per_run = evaluations.groupby([*keys, "run_id"])[list(metrics)].mean()
    grouped = per_run.groupby(level=keys)
    result = grouped.mean()
    result.insert(0, "n_runs", grouped.size())
    return result.reset_index()


def _key_of(row: Any) -> Key:
    return tuple(str(getattr(row, field)) for field in KEY_FIELDS)  # type: ignore[return-value]


def compare(
    baseline: Baseline, evaluations: pd.DataFrame, runs: pd.DataFrame | None = None
) -> list[Comparison]:
    """Every (entry, metric) of the baseline against the current evaluations.

    `evaluations` holds the rounds of done runs only. With `runs` (the run frame of every
    status: `algorithm, scenario, noise, status`) a missing key's note says whether runs
    of it exist but are not done.
    """
    metrics = sorted(baseline.tolerances)
    current = current_metrics(evaluations, metrics)
    by_key = {_key_of(row): row for row in current.itertuples(index=False)}
    comparisons = []
    for entry in baseline.entries:
        row = by_key.get(entry.key)
        for metric, reference in sorted(entry.metrics.items()):
            tolerance = baseline.tolerances[metric]
            value = math.nan if row is None else float(getattr(row, metric))
            if row is None:
                status, note = MISSING, _missing_note(entry.key, runs)
            elif math.isnan(value):
                status, note = MISSING, "metric not recorded in the current evaluations"
            elif tolerance.regression(reference, value) > tolerance.max_regression + (
                COMPARISON_SLACK
            ):
                status, note = FAIL, f"regressed by {tolerance.regression(reference, value):.4g}"
            else:
                status, note = PASS, ""
            comparisons.append(
                Comparison(entry.key, metric, reference, value, tolerance, status, note)
            )
    return comparisons


def _missing_note(key: Key, runs: pd.DataFrame | None) -> str:
    if runs is None:
        return "no evaluated done run"
    algorithm, scenario, noise, _ = key
    mine = runs[
        (runs["algorithm"] == algorithm) & (runs["scenario"] == scenario) & (runs["noise"] == noise)
    ]
    if mine.empty:
        return "no run of this algorithm, training scenario and noise in the database"
    statuses = mine["status"].value_counts().sort_index()
    listing = ", ".join(f"{status} {count}" for status, count in statuses.items())
    if (mine["status"] == "done").any():
        return f"done runs were not evaluated on this scenario (runs: {listing})"
    return f"no run is done (runs: {listing})"


def unbaselined_keys(baseline: Baseline, evaluations: pd.DataFrame) -> list[Key]:
    """Keys evaluated now that the baseline does not hold (reported, not a failure)."""
    known = {entry.key for entry in baseline.entries}
    present = {_key_of(r) for r in evaluations[list(KEY_FIELDS)].drop_duplicates().itertuples()}
    return sorted(present - known)


def exit_code(comparisons: Sequence[Comparison]) -> int:
    """2 if any baseline value is missing now, else 1 if any regressed, else 0."""
    statuses = {c.status for c in comparisons}
    if MISSING in statuses:
        return EXIT_BAD_INPUT
    return EXIT_REGRESSION if FAIL in statuses else EXIT_OK


# --------------------------------------------------------------------------- new baselines


def make_baseline(
    evaluations: pd.DataFrame,
    tolerances: Mapping[str, Tolerance],
    *,
    grid: str,
    created: str,
    commit: str | None,
) -> Baseline:
    """A baseline holding the current value of every tolerated metric of every key
    (metrics never recorded for a key are left out of its entry)."""
    metrics = sorted(tolerances)
    current = current_metrics(evaluations, metrics)
    entries = []
    for row in current.itertuples(index=False):
        values = {m: float(getattr(row, m)) for m in metrics if not math.isnan(getattr(row, m))}
        if values:
            entries.append(BaselineEntry(_key_of(row), values))
    return Baseline(
        schema=SCHEMA_VERSION,
        grid=grid,
        created=created,
        commit=commit,
        tolerances=dict(tolerances),
        entries=tuple(sorted(entries, key=lambda e: e.key)),
    )


def default_tolerances() -> dict[str, Tolerance]:
    return {metric: Tolerance(**spec) for metric, spec in DEFAULT_TOLERANCES.items()}


def baseline_changes(old: Baseline | None, new: Baseline) -> list[str]:
    """Human-readable differences between two baselines (entries and tolerances); empty
    when they agree on both."""
    if old is None:
        return [f"new baseline: {len(new.entries)} entries, metrics {sorted(new.tolerances)}"]
    lines = []
    for metric in sorted(set(old.tolerances) | set(new.tolerances)):
        before, after = old.tolerances.get(metric), new.tolerances.get(metric)
        if before != after:
            lines.append(f"tolerance {metric}: {before} -> {after}")
    old_entries = {e.key: e.metrics for e in old.entries}
    new_entries = {e.key: e.metrics for e in new.entries}
    for key in sorted(set(old_entries) - set(new_entries)):
        lines.append(f"removed {format_key(key)}")
    for key in sorted(set(new_entries) - set(old_entries)):
        lines.append(f"added {format_key(key)}: {new_entries[key]}")
    for key in sorted(set(old_entries) & set(new_entries)):
        before, after = old_entries[key], new_entries[key]
        for metric in sorted(set(before) | set(after)):
            if before.get(metric) != after.get(metric):
                lines.append(
                    f"changed {format_key(key)} {metric}: {before.get(metric)} -> "
                    f"{after.get(metric)}"
                )
    return lines
