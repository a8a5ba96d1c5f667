"""Per-run episode statistics on the runs row, so listing runs reads no episodes; the
training step of periodic evaluations.

``runs`` and ``show`` used to load every episode of every run to print a count and a
last return; at a million episodes that took tens of seconds. The writer now keeps
these columns current as it records episodes (torcs_lab.db.api.record_episode); this
revision adds them and fills them from the episodes already stored.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

SMOOTHING_EPISODES = 20  # torcs_lab.common.summaries.SMOOTHING_EPISODES when this was written

def _columns() -> list[sa.Column]:
    return [
        sa.Column("n_episodes", sa.Integer(), nullable=False, server_default="0"),
        sa.Column("episode_steps", sa.Integer(), nullable=False, server_default="0"),
        sa.Column("episode_wall_s", sa.Float(), nullable=False, server_default="0"),
        sa.Column("last_return", sa.Float(), nullable=True),
        sa.Column("best_return", sa.Float(), nullable=True),
        sa.Column("smoothed_return", sa.Float(), nullable=True),
    ]


def upgrade() -> None:
    # evaluations.step: the run's step counter when a periodic evaluation drove (eval_every);
    # NULL for evaluations of a saved checkpoint (`torcs-lab evaluate`).
    # Plain ALTER TABLE, never a batch rebuild: on SQLite a rebuilt runs table would
    # cascade into episodes (foreign keys are on) and delete them.
    op.add_column("evaluations", sa.Column("step", sa.Integer(), nullable=True))
    for col in _columns():
        op.add_column("runs", col)
    # Backfill in SQL (portable between SQLite and PostgreSQL): one pass per column.
    op.execute(
        """
        UPDATE runs SET
          n_episodes = (SELECT count(*) FROM episodes e WHERE e.run_id = runs.id),
          episode_steps = COALESCE((SELECT max(e.global_step + e.length) FROM episodes e
                                    WHERE e.run_id = runs.id), 0),
          episode_wall_s = COALESCE((SELECT sum(e.wall_s) FROM episodes e
                                     WHERE e.run_id = runs.id), 0),
          best_return = (SELECT max(e.episode_return) FROM episodes e WHERE e.run_id = runs.id),
          last_return = (SELECT e.episode_return FROM episodes e WHERE e.run_id = runs.id
                         ORDER BY e.episode_index DESC LIMIT 1)
        """
    )
    op.execute(
        f"""
        UPDATE runs SET smoothed_return = (
          SELECT avg(t.episode_return) FROM (
            SELECT e.episode_return FROM episodes e WHERE e.run_id = runs.id
            ORDER BY e.episode_index DESC LIMIT {SMOOTHING_EPISODES}) AS t)
        """
    )


def downgrade() -> None:
    # ALTER TABLE ... DROP COLUMN (SQLite >= 3.35), not a batch rebuild (see upgrade)
    for col in reversed(_columns()):
        op.drop_column("runs", col.name)
    op.drop_column("evaluations", "step")
