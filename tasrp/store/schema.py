"""The results database's tables (SQLAlchemy 2 ORM). Alembic migrations own the schema.

Every `*_at` column holds seconds since 1970-01-01 UTC read from the DATABASE's clock
(`tasrp.store.clock.db_epoch`), never a worker's, so leases compare across hosts.
A change here needs a new revision under `tasrp/store/migrations/versions/`;
tests/test_store.py checks that models and migrations agree.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    Double,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

RUN_STATUSES = ("queued", "running", "done", "failed")

# Stable constraint names, so that later migrations (batch mode on SQLite) can address them.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Experiment(Base):
    """A named grid spec; its runs are the cells of the spec as last queued."""

    __tablename__ = "experiments"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    description: Mapped[str] = mapped_column(Text, default="", server_default="")
    spec_path: Mapped[str] = mapped_column(Text)
    spec_yaml: Mapped[str] = mapped_column(Text)
    created_at: Mapped[float] = mapped_column(Double)
    updated_at: Mapped[float] = mapped_column(Double)


class ExperimentRun(Base):
    """Membership: a run (one config) may belong to several experiments."""

    __tablename__ = "experiment_runs"

    experiment_id: Mapped[int] = mapped_column(
        ForeignKey("experiments.id", ondelete="CASCADE"), primary_key=True
    )
    run_id: Mapped[int] = mapped_column(
        ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True, index=True
    )


class Run(Base):
    """One config trained then evaluated; `config_hash` (sha256 of `config_json`) is unique."""

    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint(
            "status IN ('queued', 'running', 'done', 'failed')", name="status"
        ),
        CheckConstraint("attempts >= 0 AND max_attempts >= 1", name="attempts"),
        Index("ix_runs_status_id", "status", "id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    config_hash: Mapped[str] = mapped_column(String(64), unique=True)
    config_json: Mapped[str] = mapped_column(Text)
    algorithm: Mapped[str] = mapped_column(String(40), index=True)
    scenario: Mapped[str] = mapped_column(String(20), index=True)
    noise: Mapped[str] = mapped_column(String(10), index=True)
    seed: Mapped[int] = mapped_column(Integer, index=True)
    total_env_steps: Mapped[int] = mapped_column(BigInteger)

    status: Mapped[str] = mapped_column(String(10), default="queued", server_default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    max_attempts: Mapped[int] = mapped_column(Integer, default=3, server_default="3")
    worker_id: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[float | None] = mapped_column(Double)
    heartbeat_at: Mapped[float | None] = mapped_column(Double)
    created_at: Mapped[float] = mapped_column(Double)
    started_at: Mapped[float | None] = mapped_column(Double)
    finished_at: Mapped[float | None] = mapped_column(Double)
    error: Mapped[str | None] = mapped_column(Text)

    # Reproducibility, captured by the worker of the latest attempt (every attempt's in
    # `attempts`, from schema 0003 on).
    git_commit: Mapped[str | None] = mapped_column(String(64))
    git_dirty: Mapped[bool | None] = mapped_column(Boolean)
    package_versions: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    python_version: Mapped[str | None] = mapped_column(String(40))
    device_kind: Mapped[str | None] = mapped_column(String(20))
    device_name: Mapped[str | None] = mapped_column(String(200))

    # Progress and cost.
    wall_time_s: Mapped[float] = mapped_column(Double, default=0.0, server_default="0")
    # The sum of its attempts' device time (`Attempt.device_group`); NULL where an attempt
    # before schema 0002 left it unrecorded.
    device_time_s: Mapped[float | None] = mapped_column(Double, default=0.0)
    env_steps_done: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    steps_per_second: Mapped[float | None] = mapped_column(Double)
    progress_at: Mapped[float | None] = mapped_column(Double)


ATTEMPT_OUTCOMES = ("running", "done", "released", "retry", "failed", "lost")


class Attempt(Base):
    """One claim of a run, from claim to its end: who ran it, where, on which commit, for how
    long and how far. A run trained over several device commands (each stops, checkpoints
    and releases it) has one row per command, so its provenance is not only the last one's.

    `number` counts the run's claims from 1 (a released attempt is not counted in
    `runs.attempts`, but has its row). `outcome` is `running` until the attempt ends:
    `done`, `released` (stopped and put back), `retry` (failed, queued again), `failed`, or
    `lost` (its lease expired; wall time unknown).

    `device_group` names the device the attempt's worker shared with others (schema 0004;
    NULL: its worker had the device to itself, or the row is older): an attempt's device
    time is its wall time shared among the attempts of its group open at each instant
    (tasrp.platform.queue.device_share).
    """

    __tablename__ = "attempts"
    __table_args__ = (
        UniqueConstraint("run_id", "number"),
        CheckConstraint(
            "outcome IN ('running', 'done', 'released', 'retry', 'failed', 'lost')",
            name="outcome",
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    number: Mapped[int] = mapped_column(Integer)
    worker_id: Mapped[str] = mapped_column(String(200))
    device_group: Mapped[str | None] = mapped_column(String(200), index=True)
    outcome: Mapped[str] = mapped_column(String(10), default="running")
    started_at: Mapped[float] = mapped_column(Double)
    ended_at: Mapped[float | None] = mapped_column(Double)
    env_steps_start: Mapped[int] = mapped_column(BigInteger)
    env_steps_end: Mapped[int | None] = mapped_column(BigInteger)
    wall_time_s: Mapped[float | None] = mapped_column(Double)
    device_time_s: Mapped[float | None] = mapped_column(Double)
    git_commit: Mapped[str | None] = mapped_column(String(64))
    git_dirty: Mapped[bool | None] = mapped_column(Boolean)
    python_version: Mapped[str | None] = mapped_column(String(40))
    device_kind: Mapped[str | None] = mapped_column(String(20))
    device_name: Mapped[str | None] = mapped_column(String(200))


class Curve(Base):
    """One training-curve point; (run, env_step, metric) is the natural key."""

    __tablename__ = "curves"
    __table_args__ = (UniqueConstraint("run_id", "env_step", "metric"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    env_step: Mapped[int] = mapped_column(BigInteger)
    metric: Mapped[str] = mapped_column(String(64))
    value: Mapped[float | None] = mapped_column(Double)  # NULL where the job reported NaN


class Evaluation(Base):
    """One validation round of one trained policy; (run, scenario, round) is the natural key."""

    __tablename__ = "evaluations"
    __table_args__ = (UniqueConstraint("run_id", "scenario", "round"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    scenario: Mapped[str] = mapped_column(String(20))
    round: Mapped[int] = mapped_column(Integer)
    instances: Mapped[int] = mapped_column(Integer)
    success_rate: Mapped[float] = mapped_column(Double)
    obstacle_crash_rate: Mapped[float] = mapped_column(Double)
    boundary_crash_rate: Mapped[float] = mapped_column(Double)
    inter_uav_collisions: Mapped[int] = mapped_column(Integer)
    time_to_first_capture: Mapped[float | None] = mapped_column(Double)
    captured_share: Mapped[float | None] = mapped_column(Double)
    mean_return: Mapped[float | None] = mapped_column(Double)
    mean_cost: Mapped[float | None] = mapped_column(Double)
    extras: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class Artifact(Base):
    """A file a run produced (checkpoint, policy, trajectory); (run, kind, path) is the key."""

    __tablename__ = "artifacts"
    __table_args__ = (UniqueConstraint("run_id", "kind", "path"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(40))
    path: Mapped[str] = mapped_column(String(1024))
    sha256: Mapped[str] = mapped_column(String(64))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[float] = mapped_column(Double)
