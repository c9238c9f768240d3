"""Every attempt of a run gets a row: `attempts`.

A paper-budget run trains over several device commands, each of which stops, checkpoints
and releases it; the run row keeps only the last attempt's commit and device, so a run
trained on one card and evaluated on another named only the second. An attempt row records,
per claim, the worker, commit, device, wall and device time, and the env steps it started
and ended at.

Runs from before this revision have no rows (their earlier attempts were not recorded);
the run row's own provenance remains for them.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "attempts",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("worker_id", sa.String(length=200), nullable=False),
        sa.Column("outcome", sa.String(length=10), nullable=False),
        sa.Column("started_at", sa.Double(), nullable=False),
        sa.Column("ended_at", sa.Double(), nullable=True),
        sa.Column("env_steps_start", sa.BigInteger(), nullable=False),
        sa.Column("env_steps_end", sa.BigInteger(), nullable=True),
        sa.Column("wall_time_s", sa.Double(), nullable=True),
        sa.Column("device_time_s", sa.Double(), nullable=True),
        sa.Column("git_commit", sa.String(length=64), nullable=True),
        sa.Column("git_dirty", sa.Boolean(), nullable=True),
        sa.Column("python_version", sa.String(length=40), nullable=True),
        sa.Column("device_kind", sa.String(length=20), nullable=True),
        sa.Column("device_name", sa.String(length=200), nullable=True),
        sa.CheckConstraint(
            "outcome IN ('running', 'done', 'released', 'retry', 'failed', 'lost')",
            name=op.f("ck_attempts_outcome"),
        ),
        sa.ForeignKeyConstraint(
            ["run_id"], ["runs.id"], name=op.f("fk_attempts_run_id_runs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_attempts")),
        sa.UniqueConstraint("run_id", "number", name=op.f("uq_attempts_run_id_number")),
    )
    op.create_index(op.f("ix_attempts_run_id"), "attempts", ["run_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_attempts_run_id"), table_name="attempts")
    op.drop_table("attempts")
