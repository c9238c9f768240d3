"""Writing a run's results: curves, evaluations, artifacts (one short transaction each).

Each write first locks the run row and checks the caller still holds the lease, then
upserts by the natural key ((run, env_step, metric), (run, scenario, round),
(run, kind, path)), so a retried or resumed attempt overwrites instead of duplicating.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import and_, delete, func, insert, select
from sqlalchemy.orm import Session

from tasrp.config import RunConfig
from tasrp.contract import EvaluationRow, file_sha256
from tasrp.platform.lease import Lease, assert_owner
from tasrp.store.clock import db_epoch
from tasrp.store.database import Database
from tasrp.store.schema import Artifact, Curve, Evaluation


def _upsert(session: Session, table: Any, rows: list[dict[str, Any]], keys: Sequence[str]) -> None:
    """Insert rows, replacing any row with the same `keys` (dialect upsert where there is one)."""
    if not rows:
        return
    dialect = session.get_bind().dialect.name
    if dialect in ("sqlite", "postgresql"):
        if dialect == "sqlite":
            from sqlalchemy.dialects.sqlite import insert as dialect_insert
        else:
            from sqlalchemy.dialects.postgresql import insert as dialect_insert
        statement = dialect_insert(table)
        changed = {c: statement.excluded[c] for c in rows[0] if c not in keys}
        session.execute(statement.on_conflict_do_update(index_elements=keys, set_=changed), rows)
        return
    columns = table.__table__.c
    for row in rows:
        session.execute(delete(table).where(and_(*(columns[k] == row[k] for k in keys))))
    session.execute(insert(table), rows)


def _unique_by_key(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """The last row per key: one statement may not upsert the same key twice."""
    return list({tuple(row[k] for k in keys): row for row in rows}.values())


def write_curves(db: Database, lease: Lease, rows: Sequence[tuple[int, str, float]]) -> None:
    """Upsert curve points (env_step, metric, value); NaN is stored as NULL."""
    keys = ("run_id", "env_step", "metric")
    records = []
    for env_step, metric, value in rows:
        value = float(value)
        records.append(
            {
                "run_id": lease.run_id,
                "env_step": int(env_step),
                "metric": str(metric),
                "value": None if math.isnan(value) else value,
            }
        )
    with db.session() as session:
        assert_owner(session, lease)
        _upsert(session, Curve, _unique_by_key(records, keys), keys)


def write_evaluations(db: Database, lease: Lease, rows: Sequence[EvaluationRow]) -> None:
    """Upsert evaluation rounds keyed by (scenario, round)."""
    keys = ("run_id", "scenario", "round")
    records = [
        {
            "run_id": lease.run_id,
            "scenario": row.scenario,
            "round": row.round,
            "instances": row.instances,
            "success_rate": row.success_rate,
            "obstacle_crash_rate": row.obstacle_crash_rate,
            "boundary_crash_rate": row.boundary_crash_rate,
            "inter_uav_collisions": row.inter_uav_collisions,
            "time_to_first_capture": row.time_to_first_capture,
            "captured_share": row.captured_share,
            "mean_return": row.mean_return,
            "mean_cost": row.mean_cost,
            "extras": row.extras,
        }
        for row in rows
    ]
    with db.session() as session:
        assert_owner(session, lease)
        _upsert(session, Evaluation, _unique_by_key(records, keys), keys)


def write_artifact(db: Database, lease: Lease, kind: str, path: Path) -> None:
    """Record a file (absolute path, sha256, size) under `kind`; re-recording updates it."""
    path = Path(path).resolve()
    record = {
        "run_id": lease.run_id,
        "kind": kind,
        "path": str(path),
        "sha256": file_sha256(path),  # hashed before the transaction: keep it short
        "size_bytes": path.stat().st_size,
    }
    with db.session() as session:
        assert_owner(session, lease)
        record["created_at"] = session.scalar(select(db_epoch()))
        _upsert(session, Artifact, [record], ("run_id", "kind", "path"))


def missing_evaluations(db: Database, run_id: int, config: RunConfig) -> list[str]:
    """The (scenario, round) cells of the config's protocol that have no complete row.

    A row is complete when its `instances` equals the protocol's. Returns labels such as
    'gate round 3' (empty when the evaluation is complete).
    """
    with db.session(write=False) as session:
        stored = set(
            session.execute(
                select(Evaluation.scenario, Evaluation.round).where(
                    Evaluation.run_id == run_id, Evaluation.instances == config.eval.instances
                )
            )

            .all()
        )
    return [
        f"{scenario} round {r}"
        for scenario in config.eval.scenarios
        for r in range(config.eval.rounds)
        if (scenario, r) not in stored
    ]


def row_counts(db: Database, run_id: int) -> dict[str, int]:
    """Rows stored for a run per results table."""
    tables = {"curves": Curve, "evaluations": Evaluation, "artifacts": Artifact}
    with db.session(write=False) as session:
        return {
            name: session.scalar(select(func.count()).where(table.run_id == run_id))
            for name, table in tables.items()
        }
