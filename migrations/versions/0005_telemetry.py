"""Telemetry of evaluation drives and built-in robots' races (``telemetry``).

One row per drive: who drove (``driver``: a run's name, a built-in robot's module or an
agent file's name), where, in which car, and the drive's per-step samples (position,
heading, speed, steer, accel, brake, gear, trackPos, distances, lap clock) as one
compressed Parquet file in ``data`` (about 10 bytes a sample: a 10-lap baseline is
~250 KB). The row points at the drive it belongs to: an evaluation or a
baseline (deleted with it); ``torcs-lab lap`` reads it.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "telemetry",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("evaluation_id", sa.Integer(),
                  sa.ForeignKey("evaluations.id", ondelete="CASCADE"), nullable=True),
        sa.Column("baseline_id", sa.Integer(),
                  sa.ForeignKey("baselines.id", ondelete="CASCADE"), nullable=True),
        sa.Column("driver", sa.String(200), nullable=False),
        sa.Column("track", sa.String(100), nullable=False),
        sa.Column("car", sa.String(100), nullable=False),
        sa.Column("samples", sa.Integer(), nullable=False),
        sa.Column("laps", sa.Integer(), nullable=False),
        sa.Column("hz", sa.Float(), nullable=False),
        sa.Column("format", sa.String(20), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created", sa.DateTime(), nullable=False),
    )
    op.create_index("ix_telemetry_track", "telemetry", ["track", "driver"])
    op.create_index("ix_telemetry_evaluation", "telemetry", ["evaluation_id"])
    op.create_index("ix_telemetry_baseline", "telemetry", ["baseline_id"])


def downgrade() -> None:
    op.drop_index("ix_telemetry_baseline", table_name="telemetry")
    op.drop_index("ix_telemetry_evaluation", table_name="telemetry")
    op.drop_index("ix_telemetry_track", table_name="telemetry")
    op.drop_table("telemetry")
