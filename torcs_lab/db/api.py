"""Reading and writing results: runs by name, episodes, evaluations, baselines.

Functions take ``session_or_engine``: with an ``Engine`` they open a session and
commit before returning; with a ``Session`` they only ``flush`` (the caller owns the
transaction and commits).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EpisodeRecord, EvaluationRecord
from torcs_lab.db.engine import session_scope
from torcs_lab.db.models import Baseline, Episode, Evaluation, Experiment, Run

SessionOrEngine = Session | Engine

_RUN_REF = re.compile(r"^(?:run)?(\d+)$", re.IGNORECASE)


class RunNotFoundError(LookupError):
    """A run name/id that is not in the database."""


@contextmanager
def _session(db: SessionOrEngine) -> Iterator[Session]:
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
    config: RunConfig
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


def _info(run: Run) -> RunInfo:
    return RunInfo(
        id=run.id,
        name=run_name(run.id),
        experiment=run.experiment.name,
        variant=run.variant,
        seed=run.seed,
        status=run.status,
        config=RunConfig.model_validate(run.config),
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
    )


def get_run(db: SessionOrEngine, ref: str | int) -> RunInfo:
    """The run named ``ref`` (``run12``/``12``); RunNotFoundError if there is none."""
    run_id = parse_run_ref(ref)
    with _session(db) as s:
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
    with _session(db) as s:
        q = select(Run).join(Experiment).order_by(Run.id)
        if experiment:
            q = q.where(Experiment.name == experiment)
        if status:
            q = q.where(Run.status == status)
        if variant:
            q = q.where(Run.variant == variant)
        return [_info(r) for r in s.scalars(q)]


def episode_count(db: SessionOrEngine, run_id: int) -> int:
    from sqlalchemy import func

    with _session(db) as s:
        return int(s.scalar(select(func.count()).where(Episode.run_id == run_id)) or 0)


def record_episode(db: SessionOrEngine, run_id: int, ep: EpisodeRecord) -> None:
    """Store one episode. Episodes of the run with index >= ``ep.index`` are replaced:
    a resumed trainer re-running episodes after its checkpoint overwrites them."""
    from sqlalchemy import delete

    with _session(db) as s:
        s.execute(delete(Episode).where(Episode.run_id == run_id, Episode.index >= ep.index))
        s.add(
            Episode(
                run_id=run_id,
                index=ep.index,
                global_step=ep.global_step,
                track=ep.track,
                episode_return=float(ep.episode_return),
                length=ep.length,
                termination=ep.termination,
                distance_m=float(ep.distance_m),
                laps=ep.laps,
                best_lap_s=None if ep.best_lap_s is None else float(ep.best_lap_s),
                mean_speed_kmh=float(ep.mean_speed_kmh),
                damage=float(ep.damage),
                wall_s=float(ep.wall_s),
                reward_weights={k: float(v) for k, v in ep.reward_weights.items()},
            )
        )


def delete_episodes_from(db: SessionOrEngine, run_id: int, first_index: int = 0) -> int:
    """Delete the run's episodes with index >= ``first_index``; returns how many."""
    from sqlalchemy import delete

    with _session(db) as s:
        res = s.execute(
            delete(Episode).where(Episode.run_id == run_id, Episode.index >= first_index)
        )
        return int(res.rowcount or 0)  # type: ignore[attr-defined]


def episodes_frame(db: SessionOrEngine, run_ids: list[int]) -> pd.DataFrame:
    """Episodes of ``run_ids`` as a DataFrame (one row per episode, ordered)."""
    cols = [
        "run_id",
        "index",
        "global_step",
        "track",
        "episode_return",
        "length",
        "termination",
        "distance_m",
        "laps",
        "best_lap_s",
        "mean_speed_kmh",
        "damage",
        "wall_s",
        "reward_weights",
        "created",
    ]
    with _session(db) as s:
        rows = s.scalars(
            select(Episode)
            .where(Episode.run_id.in_(run_ids))
            .order_by(Episode.run_id, Episode.index)
        ).all()
        data: list[dict[str, Any]] = [{c: getattr(r, c) for c in cols} for r in rows]
    df = pd.DataFrame(data, columns=cols)
    return df


def record_evaluation(db: SessionOrEngine, run_id: int, rec: EvaluationRecord) -> int:
    """Store one evaluation drive of run ``run_id``; returns the new row's id."""
    with _session(db) as s:
        if s.get(Run, run_id) is None:
            raise RunNotFoundError(f"no run {run_name(run_id)} in the database")
        row = Evaluation(
            run_id=run_id,
            checkpoint=str(rec.checkpoint),
            track=rec.track,
            laps=rec.laps,
            distance_before_offroad_m=float(rec.distance_before_offroad_m),
            lap_times_s=[float(t) for t in rec.lap_times_s],
            offroad_count=rec.offroad_count,
            damage=float(rec.damage),
        )
        s.add(row)
        s.flush()
        return row.id


def evaluations_frame(db: SessionOrEngine, run_ids: list[int] | None = None) -> pd.DataFrame:
    """Evaluations (of ``run_ids``, or all) with the run's experiment/variant/seed."""
    cols = [
        "run_id",
        "experiment",
        "variant",
        "seed",
        "checkpoint",
        "track",
        "laps",
        "distance_before_offroad_m",
        "lap_times_s",
        "best_lap_s",
        "offroad_count",
        "damage",
        "created",
    ]
    with _session(db) as s:
        q = (
            select(Evaluation, Run, Experiment)
            .join(Run, Evaluation.run_id == Run.id)
            .join(Experiment, Run.experiment_id == Experiment.id)
            .order_by(Evaluation.id)
        )
        if run_ids is not None:
            q = q.where(Evaluation.run_id.in_(run_ids))
        data = []
        for ev, run, exp in s.execute(q):
            data.append(
                {
                    "run_id": run.id,
                    "experiment": exp.name,
                    "variant": run.variant,
                    "seed": run.seed,
                    "checkpoint": ev.checkpoint,
                    "track": ev.track,
                    "laps": ev.laps,
                    "distance_before_offroad_m": ev.distance_before_offroad_m,
                    "lap_times_s": list(ev.lap_times_s),
                    "best_lap_s": min(ev.lap_times_s) if ev.lap_times_s else None,
                    "offroad_count": ev.offroad_count,
                    "damage": ev.damage,
                    "created": ev.created,
                }
            )
    return pd.DataFrame(data, columns=cols)


@dataclass(frozen=True)
class BaselineInfo:
    id: int
    driver: str
    track: str
    car: str
    laps: int
    best_lap_s: float | None
    lap_times_s: list[float]
    created: datetime


def record_baseline(
    db: SessionOrEngine,
    *,
    driver: str,
    track: str,
    car: str,
    laps: int,
    lap_times_s: list[float],
    best_lap_s: float | None = None,
) -> int:
    """Store the lap times of a built-in robot (``best_lap_s`` defaults to the minimum)."""
    times = [float(t) for t in lap_times_s]
    if best_lap_s is None and times:
        best_lap_s = min(times)
    with _session(db) as s:
        row = Baseline(
            driver=driver, track=track, car=car, laps=laps, best_lap_s=best_lap_s, lap_times_s=times
        )
        s.add(row)
        s.flush()
        return row.id


def baselines(
    db: SessionOrEngine,
    *,
    track: str | None = None,
    car: str | None = None,
    driver: str | None = None,
) -> list[BaselineInfo]:
    """Stored baseline rows, newest first, optionally filtered."""
    with _session(db) as s:
        q = select(Baseline).order_by(Baseline.id.desc())
        if track:
            q = q.where(Baseline.track == track)
        if car:
            q = q.where(Baseline.car == car)
        if driver:
            q = q.where(Baseline.driver == driver)
        return [
            BaselineInfo(
                b.id, b.driver, b.track, b.car, b.laps, b.best_lap_s, list(b.lap_times_s), b.created
            )
            for b in s.scalars(q)
        ]


def best_baseline_lap(
    db: SessionOrEngine, track: str, car: str | None = None
) -> tuple[str, float] | None:
    """(driver, lap seconds) of the fastest built-in robot lap on ``track`` (and ``car``)."""
    best: tuple[str, float] | None = None
    for b in baselines(db, track=track, car=car):
        if b.best_lap_s is not None and (best is None or b.best_lap_s < best[1]):
            best = (b.driver, b.best_lap_s)
    return best
