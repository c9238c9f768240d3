"""Runs record their share of the device: `device_time_s`.

A run trained in a vmapped seed group, or by one of several workers on one GPU, spends
the group's wall time while the device works for others too. `device_time_s` accumulates,
per attempt, the wall time divided by the runs that shared the device (the group's members
times the workers on the device), so Table 8 compares algorithms by what each run cost.

Runs that already spent wall time get NULL (how many shared the device then was not
recorded, and a sum with an unknown part stays unknown); runs that never ran start at 0.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("device_time_s", sa.Double(), nullable=True))
    op.execute("UPDATE runs SET device_time_s = 0 WHERE wall_time_s = 0")


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("device_time_s")
