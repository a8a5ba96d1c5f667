"""Which node trained each attempt of a run (``runs.nodes``).

A run may be trained in several attempts: a worker or a cluster node dies and the run
resumes elsewhere from its last checkpoint (the Ray executor, ``torcs-lab run
--executor ray``). ``nodes`` is a JSON list with one entry per attempt, appended when
the attempt claims the run: the attempt number, the executor, the Ray node id and its
address, the host name, the worker id and when it started; ``ended`` and ``status`` are
filled in when the attempt finishes. NULL for runs trained before this revision (and by
the local executor, whose ``host`` and ``worker_id`` say the same).

Plain ``ADD COLUMN`` / ``DROP COLUMN``, no table rebuild (no batch mode): on SQLite a
rebuild drops ``runs``, and with foreign keys on that would cascade into ``episodes``.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("runs", sa.Column("nodes", sa.JSON(), nullable=True))


def downgrade() -> None:
    op.drop_column("runs", "nodes")  # SQLite >= 3.35: ALTER TABLE DROP COLUMN, no rebuild
