"""A lease: which worker's attempt holds a run, and the check every write under it makes.

The queue (tasrp.platform.queue) grants, renews and ends leases; the result writers
(tasrp.platform.results) check them. Both lock the run row first, so a write under an
expired or stolen lease fails with LeaseLost instead of landing beside the new owner's.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import ColumnElement, select
from sqlalchemy.orm import Session

from tasrp.contract import LeaseLost
from tasrp.store.schema import Run


@dataclass(frozen=True)
class Lease:
    """A claimed run, held by `worker_id` for attempt number `attempt`."""

    run_id: int
    worker_id: str
    attempt: int
    config_hash: str
    config_json: str


def owned(lease: Lease) -> ColumnElement[bool]:
    """The lease's (run, worker, attempt) still holds the run."""
    return (
        (Run.id == lease.run_id)
        & (Run.worker_id == lease.worker_id)
        & (Run.attempts == lease.attempt)
        & (Run.status == "running")
    )


def lost(lease: Lease) -> LeaseLost:
    """The error for a write under `lease` after it stopped holding the run."""
    return LeaseLost(f"run {lease.run_id} attempt {lease.attempt} is no longer {lease.worker_id}'s")


def assert_owner(session: Session, lease: Lease) -> None:
    """Lock the run row and check the lease is still ours; raises LeaseLost otherwise."""
    held = session.scalar(select(Run.id).where(owned(lease)).with_for_update())
    if held is None:
        raise lost(lease)
