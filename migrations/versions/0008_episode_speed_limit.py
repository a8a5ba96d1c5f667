"""The rev limiter each training episode drove under (``episodes.speed_limit_kmh``).

A run's ``speed_limit_kmh`` is a schedule that its config gives, or a limit the agent earns
(``EarnedSpeedLimit``), which only the episodes themselves can tell: this column keeps
each episode's. NULL for an episode without a limit, and for episodes recorded before this
revision (runs 160-171 of results/beyond ran under schedules: their config gives them).

Plain ``ADD COLUMN``, no table rebuild (see 0006).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-22
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("episodes", sa.Column("speed_limit_kmh", sa.Float(), nullable=True))


def downgrade() -> None:
    op.drop_column("episodes", "speed_limit_kmh")
