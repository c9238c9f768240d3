"""Helpers for the platform tests: a tiny valid grid, the PostgreSQL test database."""

from __future__ import annotations

from typing import Any

from tasrp.platform.grid import Grid, parse_grid
from tasrp.platform.lease import Lease
from tasrp.platform.queue import claim_batch
from tasrp.store.database import Database, create_database_engine

POSTGRES_ENV = "TASRP_TEST_POSTGRES_URL"


def reset_postgres(url: str) -> None:
    """Drop everything in the test database's public schema."""
    engine = create_database_engine(url)
    try:
        with engine.begin() as connection:
            connection.exec_driver_sql("DROP SCHEMA IF EXISTS public CASCADE")
            connection.exec_driver_sql("CREATE SCHEMA public")
    finally:
        engine.dispose()


def tiny_grid(
    name: str = "tiny",
    algorithms: str = "[mappo]",
    seeds: str = "[0, 1]",
    noise: str = "[clean]",
    num_envs: int = 16,
    max_attempts: int = 3,
) -> Grid:
    """A small valid grid (16 envs x 24 steps per iteration, 3 iterations)."""
    return parse_grid(
        f"""
name: {name}
base: {{train: {{num_envs: {num_envs}, hidden_sizes: [32, 32]}}}}
grid: {{algorithm: {algorithms}, noise: {noise}, seed: {seeds}}}
eval: {{rounds: 2, instances: 8}}
budget: {{total_env_steps: {num_envs * 24 * 3}}}
max_attempts: {max_attempts}
""",
        f"{name}.yaml",
    )


def claim_one(db: Database, worker_id: str, **options: Any) -> Lease | None:
    """A batch of one (`claim_batch(db, worker_id, 1, ...)`): its lease, or None."""
    leases = claim_batch(db, worker_id, 1, **options)
    return leases[0] if leases else None
