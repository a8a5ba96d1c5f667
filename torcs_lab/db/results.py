"""Evaluations of trained runs and the lap times of TORCS's built-in robots.

Functions take ``session_or_engine`` as in ``torcs_lab.db.api``.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

from sqlalchemy import delete, select

from torcs_lab.common.records import EvaluationRecord
from torcs_lab.db.api import RunNotFoundError, SessionOrEngine, run_name, session_for
from torcs_lab.db.models import Baseline, Evaluation, Experiment, Run

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd


def record_evaluation(db: SessionOrEngine, run_id: int, rec: EvaluationRecord) -> int:
    """Store one evaluation drive of run ``run_id``; returns the new row's id."""
    with session_for(db) as s:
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
            step=rec.step,
        )
        s.add(row)
        s.flush()
        return row.id


def evaluations_frame(db: SessionOrEngine, run_ids: list[int] | None = None) -> pd.DataFrame:
    """Evaluations (of ``run_ids``, or all) with the run's experiment/variant/seed."""
    import pandas as pd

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
        "step",
    ]
    with session_for(db) as s:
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
                    "step": ev.step,
                }
            )
    return pd.DataFrame(data, columns=cols)


def evaluations_of(db: SessionOrEngine, run_id: int) -> list[EvaluationRecord]:
    """A run's evaluations, oldest first (periodic ones carry their training step)."""
    with session_for(db) as s:
        rows = s.scalars(select(Evaluation).where(Evaluation.run_id == run_id)
                         .order_by(Evaluation.id)).all()
        return [EvaluationRecord(checkpoint=r.checkpoint, track=r.track, laps=r.laps,
                                 distance_before_offroad_m=r.distance_before_offroad_m,
                                 lap_times_s=list(r.lap_times_s),
                                 offroad_count=r.offroad_count, damage=r.damage, step=r.step)
                for r in rows]


def delete_evaluations_after(db: SessionOrEngine, run_id: int, step: int) -> int:
    """Delete the run's periodic evaluations made after training step ``step`` (a resumed
    run redoes them); returns how many."""
    with session_for(db) as s:
        res = s.execute(delete(Evaluation).where(Evaluation.run_id == run_id,
                                                 Evaluation.step.is_not(None),
                                                 Evaluation.step > step))
        return int(res.rowcount or 0)  # type: ignore[attr-defined]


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
    with session_for(db) as s:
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
    with session_for(db) as s:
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
