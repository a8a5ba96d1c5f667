"""Simulator steps of each training episode's scripted lead-in (``episodes.lead_in_steps``).

With ``random_start`` a scripted driver takes the car from the grid to a point along the
lap before the agent drives (``torcs_lab.training.lead_in``). Those steps are simulator
time only, outside the episode's ``length`` and the run's step budget; this column keeps
how many there were, so that a run's full simulator cost can be counted. 0 for an episode
that started on the grid; NULL for episodes recorded before this revision (runs 110-123 of
results/beyond were trained with random starts before it: their counts are unknown).

Plain ``ADD COLUMN``, no table rebuild (see 0006).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("episodes", sa.Column("lead_in_steps", sa.Integer(), nullable=True))


def downgrade() -> None:
    op.drop_column("episodes", "lead_in_steps")
