"""SQLAlchemy 2 models of the results database.

The schema is owned by the Alembic migrations in ``migrations/versions``; these
models must match the head revision (a test compares them). Keep the SQL
portable: SQLite by default, PostgreSQL for a database shared by several machines.
Timestamps are naive UTC (``utcnow()``).
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from torcs_lab.db.runinfo import utcnow

RUN_STATUSES = ("queued", "running", "done", "failed", "cancelled")


def new_run_uid() -> str:
    """A fresh ``runs.uid``: 32 random hex digits."""
    return uuid.uuid4().hex


class Base(DeclarativeBase):
    pass


class Experiment(Base):
    __tablename__ = "experiments"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)

    runs: Mapped[list[Run]] = relationship(back_populates="experiment")


class Run(Base):
    __tablename__ = "runs"
    __table_args__ = (
        Index("ix_runs_status", "status"),
        Index("ix_runs_key", "experiment_id", "variant", "seed", "config_hash"),
        Index("ux_runs_uid", "uid", unique=True),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id"))
    variant: Mapped[str] = mapped_column(String(200))
    seed: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(20), default="queued")
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    config_hash: Mapped[str] = mapped_column(String(64))
    steps: Mapped[int] = mapped_column(Integer)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    finished: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    git_commit: Mapped[str | None] = mapped_column(String(64), nullable=True)
    git_dirty: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    package_versions: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    host: Mapped[str | None] = mapped_column(String(200), nullable=True)
    worker_id: Mapped[str | None] = mapped_column(String(200), nullable=True)
    heartbeat: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    checkpoint_dir: Mapped[str | None] = mapped_column(Text, nullable=True)
    resume: Mapped[bool] = mapped_column(Boolean, default=False)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    steps_done: Mapped[int] = mapped_column(Integer, default=0)
    # Episode statistics, kept current by db.api.record_episode (migration 0003), so that
    # listing runs reads no episodes. smoothed_return: mean of the last SMOOTHING_EPISODES.
    n_episodes: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    episode_steps: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    episode_wall_s: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")
    last_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    best_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    smoothed_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    # A random id unique to the run (migration 0004): the key of its checkpoint folder
    # (runs/run<ID>-<UID12>), recorded in every checkpoint; see experiments.queue.
    uid: Mapped[str | None] = mapped_column(String(32), default=new_run_uid, nullable=True)
    # One entry per attempt (migration 0006): which node trained it (the Ray executor:
    # node id, address, host, worker, started, ended, status); see experiments.queue.
    nodes: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)

    experiment: Mapped[Experiment] = relationship(back_populates="runs")

    @property
    def name(self) -> str:
        return f"run{self.id}"


class Episode(Base):
    __tablename__ = "episodes"
    __table_args__ = (UniqueConstraint("run_id", "episode_index", name="uq_episodes_run_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column("episode_index", Integer)
    global_step: Mapped[int] = mapped_column(Integer)
    track: Mapped[str] = mapped_column(String(100))
    episode_return: Mapped[float] = mapped_column(Float)
    length: Mapped[int] = mapped_column(Integer)
    termination: Mapped[str] = mapped_column(String(50))
    distance_m: Mapped[float] = mapped_column(Float)
    laps: Mapped[int] = mapped_column(Integer)
    best_lap_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    mean_speed_kmh: Mapped[float] = mapped_column(Float)
    damage: Mapped[float] = mapped_column(Float)
    wall_s: Mapped[float] = mapped_column(Float)
    reward_weights: Mapped[dict[str, Any]] = mapped_column(JSON)
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    # the scripted lead-in's simulator steps before the agent drove (random_start); NULL:
    # recorded before migration 0007
    lead_in_steps: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # the rev limiter the episode drove under (km/h; RunConfig.speed_limit_kmh); NULL: no
    # limit, or recorded before migration 0008
    speed_limit_kmh: Mapped[float | None] = mapped_column(Float, nullable=True)


class Evaluation(Base):
    __tablename__ = "evaluations"
    __table_args__ = (Index("ix_evaluations_run", "run_id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    checkpoint: Mapped[str] = mapped_column(Text)
    track: Mapped[str] = mapped_column(String(100))
    laps: Mapped[int] = mapped_column(Integer)
    distance_before_offroad_m: Mapped[float] = mapped_column(Float)
    lap_times_s: Mapped[list[float]] = mapped_column(JSON)
    offroad_count: Mapped[int] = mapped_column(Integer)
    damage: Mapped[float] = mapped_column(Float)
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    # the training step of a periodic evaluation (eval_every); NULL for `evaluate` (0003)
    step: Mapped[int | None] = mapped_column(Integer, nullable=True)


class Baseline(Base):
    """Lap times of a built-in TORCS robot (added in revision 0002)."""

    __tablename__ = "baselines"
    __table_args__ = (Index("ix_baselines_track", "track", "car"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    driver: Mapped[str] = mapped_column(String(100))
    track: Mapped[str] = mapped_column(String(100))
    car: Mapped[str] = mapped_column(String(100))
    laps: Mapped[int] = mapped_column(Integer)
    best_lap_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    lap_times_s: Mapped[list[float]] = mapped_column(JSON)
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Telemetry(Base):
    """One drive's per-step samples as a Parquet file (added in revision 0005); see
    ``torcs_lab.db.telemetry``."""

    __tablename__ = "telemetry"
    __table_args__ = (
        Index("ix_telemetry_track", "track", "driver"),
        Index("ix_telemetry_evaluation", "evaluation_id"),
        Index("ix_telemetry_baseline", "baseline_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    evaluation_id: Mapped[int | None] = mapped_column(
        ForeignKey("evaluations.id", ondelete="CASCADE"), nullable=True)
    baseline_id: Mapped[int | None] = mapped_column(
        ForeignKey("baselines.id", ondelete="CASCADE"), nullable=True)
    driver: Mapped[str] = mapped_column(String(200))
    track: Mapped[str] = mapped_column(String(100))
    car: Mapped[str] = mapped_column(String(100))
    samples: Mapped[int] = mapped_column(Integer)
    laps: Mapped[int] = mapped_column(Integer)
    hz: Mapped[float] = mapped_column(Float)
    format: Mapped[str] = mapped_column(String(20))
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
