"""Re-evaluating a finished run's stored policy (`tasrp evaluate`), beside what it recorded.

    found = find_policy(db, "3", Path.cwd())         # the run, its config, its policy file
    protocol = evaluation_protocol(found.config, rounds=1, instances=8)
    result = reevaluate(found, protocol)             # on whatever device JAX has
    result.rows                                      # one dict per (scenario, round)

The policy file is the run's `policy` artifact (`tasrp.training.job` writes it beside the
trajectories; `tasrp db merge` copies it into the artifact folder), its path resolved as
the report resolves trajectory paths: a relative one (a merged run's) against
`artifact_root`, the folder the merge ran from. Its sha256 must be the recorded one.

A re-evaluated round is compared with the run's recorded round of the same scenario and
index only where the episodes are the same ones: the same protocol (test or validation) and
seed as the run's `config.eval`, and as many instances as the recorded row (a round's
episode keys depend on those, not on how many rounds are run: `tasrp.training.evaluate`).
Nothing is written to the database: every read is a read-only session.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tasrp.config import (
    TEST_PROTOCOL,
    VALIDATION_PROTOCOL,
    VALIDATION_SCENARIOS,
    EvalConfig,
    RunConfig,
    config_from_json,
)
from tasrp.contract import POLICY_ARTIFACT, file_sha256
from tasrp.store.database import Database
from tasrp.store.export_queries import EVALUATION_COLUMNS, find_run, run_record

# The metrics of a round, in the order the export writes them (`extras` last).
METRICS = EVALUATION_COLUMNS[EVALUATION_COLUMNS.index("instances") + 1:]
PROTOCOLS = (TEST_PROTOCOL, VALIDATION_PROTOCOL)


class ReevaluationError(ValueError):
    """Bad input for a re-evaluation (exit 2): an unknown run, a run without a policy, a
    missing or corrupt policy file, a bad protocol override."""


@dataclass(frozen=True)
class StoredPolicy:
    """A done run's identity, config, recorded rounds and policy file (path checked)."""

    run_id: int
    config_hash: str
    config: RunConfig
    policy_path: Path
    recorded: dict[tuple[str, int], dict[str, Any]]  # (scenario, round) -> row (METRICS)


@dataclass(frozen=True)
class Reevaluation:
    """The protocol run, the run's own, and one row per re-evaluated (scenario, round):
    `scenario`, `round`, `instances`, every METRICS value, `recorded` (the run's row of the
    same episodes, or None) and `comparison` (equal, differs: ..., or why not compared)."""

    run: StoredPolicy
    protocol: EvalConfig
    rows: list[dict[str, Any]]


def find_policy(db: Database, run_ref: str, artifact_root: Path) -> StoredPolicy:
    """The done run `run_ref` (an id or a unique config-hash prefix, as `tasrp runs show`
    takes) with its config, recorded rounds and policy file; raises ReevaluationError."""
    run_id = find_run(db, run_ref)
    if run_id is None:
        raise ReevaluationError(
            f"no run {run_ref!r} (give an id or a unique config-hash prefix)"
        )
    record = run_record(db, run_id)
    run = record["run"]
    config_hash, config_json, status = run["config_hash"], run["config_json"], run["status"]
    artifacts = [a for a in record["artifacts"] if a["kind"] == POLICY_ARTIFACT]
    label = f"run {run_id} ({config_hash[:12]})"
    if not artifacts:
        why = (
            "runs finished before policies were kept have none; retrain it to get one"
            if status == "done" else f"it is {status}, and only a finished run has one"
        )
        raise ReevaluationError(f"{label} has no policy artifact: {why}")
    if len(artifacts) > 1:
        raise ReevaluationError(f"{label} records {len(artifacts)} policy artifacts, not one")
    [artifact] = artifacts
    stored = Path(artifact["path"])
    path = stored if stored.is_absolute() else Path(artifact_root) / stored
    if not path.is_file():
        raise ReevaluationError(f"{label}: its policy file {path} is missing")
    if file_sha256(path) != artifact["sha256"]:
        raise ReevaluationError(f"{label}: its policy file {path} differs from its recorded sha256")
    recorded = {
        (e["scenario"], e["round"]): {"instances": e["instances"]}
        | {metric: e[metric] for metric in METRICS}
        for e in record["evaluations"]
    }
    config = config_from_json(config_json, recorded=True)
    return StoredPolicy(run_id, config_hash, config, path, recorded)


def evaluation_protocol(
    config: RunConfig,
    *,
    rounds: int | None = None,
    instances: int | None = None,
    seed: int | None = None,
    scenarios: tuple[str, ...] | None = None,
    protocol: str | None = None,
) -> EvalConfig:
    """The run's `config.eval` with the given fields replaced; raises ReevaluationError on
    rounds or instances below 1, an unknown scenario or protocol."""
    for name, value in (("rounds", rounds), ("instances", instances)):
        if value is not None and value < 1:
            raise ReevaluationError(f"--{name} must be at least 1, got {value}")
    unknown = [s for s in scenarios or () if s not in VALIDATION_SCENARIOS]
    if unknown:
        raise ReevaluationError(
            f"unknown scenario {unknown[0]!r}: allowed: {list(VALIDATION_SCENARIOS)}"
        )
    if protocol is not None and protocol not in PROTOCOLS:
        raise ReevaluationError(f"unknown protocol {protocol!r}: allowed: {list(PROTOCOLS)}")
    changes = {
        "rounds": rounds, "instances": instances, "seed": seed,
        "scenarios": tuple(dict.fromkeys(scenarios)) if scenarios else None,
        "protocol": protocol,
    }
    return dataclasses.replace(
        config.eval, **{k: v for k, v in changes.items() if v is not None}
    )


def reevaluate(run: StoredPolicy, protocol: EvalConfig) -> Reevaluation:
    """Evaluate the run's policy file on `protocol` (`tasrp.training.evaluate`); each round
    beside the run's recorded one where they are the same episodes (module docstring).
    Raises ReevaluationError when the file is not this run's policy."""
    from tasrp.training.checkpoint import CheckpointError
    from tasrp.training.evaluate import evaluate_policy_file

    config = dataclasses.replace(run.config, eval=protocol)
    try:
        result = evaluate_policy_file(config, run.policy_path)
    except CheckpointError as err:
        raise ReevaluationError(f"policy file {run.policy_path}: {err}") from None
    own = run.config.eval
    same_stream = (protocol.protocol, protocol.seed) == (own.protocol, own.seed)
    rows = []
    for row in result.rows:
        values = {metric: getattr(row, metric) for metric in METRICS}
        recorded = run.recorded.get((row.scenario, row.round))
        if not same_stream:
            recorded, comparison = None, (
                f"not compared: the run recorded the {own.protocol} protocol, seed {own.seed}"
            )
        elif recorded is None:
            comparison = "not compared: the run recorded no such round"
        elif recorded["instances"] != row.instances:
            comparison = (
                f"not compared: the recorded rows differ in instances ({recorded['instances']} "
                f"recorded, {row.instances} here)"
            )
            recorded = None
        else:
            recorded = {metric: recorded[metric] for metric in METRICS}
            comparison = _comparison(values, recorded)
        rows.append(
            {"scenario": row.scenario, "round": row.round, "instances": row.instances}
            | values | {"recorded": recorded, "comparison": comparison}
        )
    return Reevaluation(run, protocol, rows)


def _comparison(values: dict[str, Any], recorded: dict[str, Any]) -> str:
    """'equal', or 'differs: ' and each metric that differs with its recorded value."""
    different = [m for m in METRICS if not _same(values[m], recorded[m])]
    if not different:
        return "equal"
    return "differs: " + ", ".join(
        f"{m} {values[m]} (recorded {recorded[m]})" for m in different
    )


def _same(a: Any, b: Any) -> bool:
    """Exact equality, None (undefined, NaN) equal to itself, dicts key by key."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b
