"""Attempts name the device they shared: `attempts.device_group`.

A run's device time was its attempt's wall time over the batch's members times the
workers one `tasrp run` started on the GPU (`--device-workers`), whether or not those
workers held anything: a batch that had the card alone while a sibling worker's queue was
empty was still charged half of it. The attempt row now records the worker's device group
(`tasrp worker --device-group`, set by `tasrp run` per GPU), and an attempt's end shares its
wall time among the attempts of its group open at each instant
(tasrp.platform.queue.device_share).

Rows recorded before this revision get NULL and keep the device time they were given;
nothing is recomputed.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-24
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.add_column(sa.Column("device_group", sa.String(length=200), nullable=True))
        batch.create_index(op.f("ix_attempts_device_group"), ["device_group"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("attempts") as batch:
        batch.drop_index(op.f("ix_attempts_device_group"))
        batch.drop_column("device_group")
