"""Runs by name: lookup, listing, config and checkpoint folder.

Episodes are in ``torcs_lab.db.episodes``, evaluations and baselines in
``torcs_lab.db.results``. Functions take ``session_or_engine``: with an ``Engine`` they
open a session and commit before returning; with a ``Session`` they only ``flush`` (the
caller owns the transaction and commits).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import Engine, select
from sqlalchemy.orm import Session, contains_eager

from torcs_lab.db.engine import session_scope
from torcs_lab.db.models import Experiment, Run
from torcs_lab.db.runinfo import RunInfo, RunNotFoundError, parse_run_ref, run_name

if TYPE_CHECKING:  # pragma: no cover
    from torcs_lab.common.config import RunConfig

SessionOrEngine = Session | Engine


@contextmanager
def session_for(db: SessionOrEngine) -> Iterator[Session]:
    """The caller's session (flushed, not committed), or a new one for an engine."""
    if isinstance(db, Session):
        yield db
        db.flush()
        return
    with session_scope(db) as s:
        yield s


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
