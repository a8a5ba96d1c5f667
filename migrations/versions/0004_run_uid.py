"""A unique id per run (``runs.uid``): the key of the run's checkpoint folder.

Checkpoint folders used to be named after the run (``runs/run12``), so two databases
in one folder shared them: training run12 of one deleted the other's checkpoints, and
evaluating one evaluated the other's agent. From this revision a run's folder is
``runs/run<ID>-<UID12>`` and every checkpoint records the run's uid, which resume and
``evaluate`` check. Existing runs get a fresh random uid; their recorded checkpoint
folders are left as they are (their checkpoints carry no uid: checked by config hash).

No table is rebuilt (no batch mode): on SQLite a rebuild drops ``runs``, and with
foreign keys on (torcs-lab's connections) that would cascade into ``episodes``. So the
column stays nullable in the schema; torcs-lab always fills it (``models.new_run_uid``).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("runs", sa.Column("uid", sa.String(32), nullable=True))
    # 32 random hex digits per existing run, in SQL (so that offline mode renders it too)
    if op.get_context().dialect.name == "postgresql":
        op.execute("UPDATE runs SET uid = replace(gen_random_uuid()::text, '-', '')")
    else:
        op.execute("UPDATE runs SET uid = lower(hex(randomblob(16)))")
    op.create_index("ux_runs_uid", "runs", ["uid"], unique=True)


def downgrade() -> None:
    op.drop_index("ux_runs_uid", table_name="runs")
    op.drop_column("runs", "uid")  # SQLite >= 3.35: ALTER TABLE DROP COLUMN, no rebuild
