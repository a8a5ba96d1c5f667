"""Runs by name: lookup, listing, config and checkpoint folder.

Episodes are in ``torcs_lab.db.episodes``, evaluations and baselines in
``torcs_lab.db.results``. Functions take ``session_or_engine``: with an ``Engine`` they
open a session and commit before returning; with a ``Session`` they only ``flush`` (the
caller owns the transaction and commits).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, contains_eager

from torcs_lab.db.engine import session_scope
from torcs_lab.db.models import Experiment, Run

if TYPE_CHECKING:  # pragma: no cover
    from torcs_lab.common.config import RunConfig

SessionOrEngine = Session | Engine

_RUN_REF = re.compile(r"^(?:run)?(\d+)$", re.IGNORECASE)


class RunNotFoundError(LookupError):
    """A run name/id that is not in the database."""


@contextmanager
def session_for(db: SessionOrEngine) -> Iterator[Session]:
    """The caller's session (flushed, not committed), or a new one for an engine."""
    if isinstance(db, Session):
        yield db
        db.flush()
        return
    with session_scope(db) as s:
        yield s


def run_name(run_id: int) -> str:
    """How the CLI names a run: ``run12``."""
    return f"run{run_id}"


def parse_run_ref(ref: str | int) -> int:
    """``"run12"``, ``"12"`` or ``12`` -> 12; ValueError names what is allowed."""
    if isinstance(ref, int):
        return ref
    m = _RUN_REF.match(ref.strip())
    if not m:
        raise ValueError(f"bad run name {ref!r}: expected a run as the CLI prints it, e.g. run12")
    return int(m.group(1))


@dataclass(frozen=True)
class RunInfo:
    """A run's row, detached from the session."""

    id: int
    name: str
    experiment: str
    variant: str
    seed: int
    status: str
    config_data: dict[str, Any]  # the stored JSON; ``config`` validates it on first use
    config_hash: str
    steps: int
    steps_done: int
    note: str | None
    checkpoint_dir: Path | None
    created: datetime
    started: datetime | None
    finished: datetime | None
    heartbeat: datetime | None
    attempts: int
    worker_id: str | None
    host: str | None
    git_commit: str | None
    git_dirty: bool | None
    error: str | None
    # episode statistics (kept on the runs row by torcs_lab.db.episodes.record_episode)
    n_episodes: int = 0
    episode_steps: int = 0  # the step counter at the end of the last episode
    episode_wall_s: float = 0.0
    last_return: float | None = None
    best_return: float | None = None
    smoothed_return: float | None = None  # mean of the last SMOOTHING_EPISODES

    @cached_property
    def config(self) -> RunConfig:
        """The resolved config the run was (or will be) trained with."""
        from torcs_lab.common.config import RunConfig  # pydantic: only when a config is read

        return RunConfig.model_validate(self.config_data)


def _info(run: Run) -> RunInfo:
    return RunInfo(
        id=run.id,
        name=run_name(run.id),
        experiment=run.experiment.name,
        variant=run.variant,
        seed=run.seed,
        status=run.status,
        config_data=run.config,
        config_hash=run.config_hash,
        steps=run.steps,
        steps_done=run.steps_done,
        note=run.note,
        checkpoint_dir=Path(run.checkpoint_dir) if run.checkpoint_dir else None,
        created=run.created,
        started=run.started,
        finished=run.finished,
        heartbeat=run.heartbeat,
        attempts=run.attempts,
        worker_id=run.worker_id,
        host=run.host,
        git_commit=run.git_commit,
        git_dirty=run.git_dirty,
        error=run.error,
        n_episodes=run.n_episodes or 0,
        episode_steps=run.episode_steps or 0,
        episode_wall_s=run.episode_wall_s or 0.0,
        last_return=run.last_return,
        best_return=run.best_return,
        smoothed_return=run.smoothed_return,
    )


def get_run(db: SessionOrEngine, ref: str | int) -> RunInfo:
    """The run named ``ref`` (``run12``/``12``); RunNotFoundError if there is none."""
    run_id = parse_run_ref(ref)
    with session_for(db) as s:
        run = s.get(Run, run_id)
        if run is None:
            raise RunNotFoundError(f"no run {run_name(run_id)} in the database")
        return _info(run)


def run_config(db: SessionOrEngine, ref: str | int) -> RunConfig:
    """The resolved config a run was (or will be) trained with."""
    return get_run(db, ref).config


def run_checkpoint_dir(db: SessionOrEngine, ref: str | int) -> Path:
    """The run's checkpoint folder (``.../runs/run<ID>``), as recorded when it was queued."""
    info = get_run(db, ref)
    if info.checkpoint_dir is None:
        raise RunNotFoundError(f"{info.name} has no checkpoint folder recorded")
    return info.checkpoint_dir


def list_runs(
    db: SessionOrEngine,
    *,
    experiment: str | None = None,
    status: str | None = None,
    variant: str | None = None,
) -> list[RunInfo]:
    """Runs ordered by id, optionally filtered."""
    with session_for(db) as s:
        q = select(Run).join(Experiment).options(contains_eager(Run.experiment)).order_by(Run.id)
        if experiment:
            q = q.where(Experiment.name == experiment)
        if status:
            q = q.where(Run.status == status)
        if variant:
            q = q.where(Run.variant == variant)
        return [_info(r) for r in s.scalars(q)]
