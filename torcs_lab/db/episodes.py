"""Training episodes: recording them, the per-run statistics kept beside them, and reads
that fetch only what a command shows.

Every episode write also updates the run's statistics columns (``n_episodes``,
``episode_steps``, ``episode_wall_s``, ``last_return``, ``best_return``,
``smoothed_return``), so ``runs`` lists a database of millions of episodes from the
runs table alone. A write that replaces episodes (a resumed run re-running episodes after
its checkpoint) recomputes them from the run's episodes instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from sqlalchemy import case, delete, func, select, update
from sqlalchemy.orm import Session

from torcs_lab.common.records import EpisodeRecord, LeadInSteps
from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db.api import SessionOrEngine, session_for
from torcs_lab.db.models import Episode, Run

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

EPISODE_COLUMNS: tuple[str, ...] = (
    "run_id", "index", "global_step", "track", "episode_return", "length", "termination",
    "distance_m", "laps", "best_lap_s", "mean_speed_kmh", "damage", "wall_s",
    "reward_weights", "created", "lead_in_steps", "speed_limit_kmh",
)
"""The columns of ``episodes_frame`` (``index`` is the episode's 0-based number)."""


def lead_in_steps(db: SessionOrEngine, run_id: int) -> LeadInSteps:
    """The simulator steps of run ``run_id``'s scripted lead-ins (``random_start``), the
    episodes that had one, and the episodes recorded before the count was kept."""
    with session_for(db) as s:
        total, episodes, unknown = s.execute(select(
            func.coalesce(func.sum(Episode.lead_in_steps), 0),
            func.coalesce(func.sum(case((Episode.lead_in_steps > 0, 1), else_=0)), 0),
            func.coalesce(func.sum(case((Episode.lead_in_steps.is_(None), 1), else_=0)), 0),
        ).where(Episode.run_id == run_id)).one()
    return LeadInSteps(int(total), int(episodes), int(unknown))


def speed_limits(db: SessionOrEngine, run_id: int) -> list[tuple[int, int, float | None]]:
    """Run ``run_id``'s episodes as ``(index, global_step, speed limit km/h)``, in order
    (None: no limit, or not recorded: before migration 0008)."""
    with session_for(db) as s:
        rows = s.execute(select(Episode.index, Episode.global_step, Episode.speed_limit_kmh)
                         .where(Episode.run_id == run_id).order_by(Episode.index)).all()
    return [(int(k), int(at), None if v is None else float(v)) for k, at, v in rows]


def episode_count(db: SessionOrEngine, run_id: int) -> int:
    with session_for(db) as s:
        return int(s.scalar(select(func.count()).where(Episode.run_id == run_id)) or 0)


def _smoothed(s: Session, run_id: int, n: int = SMOOTHING_EPISODES) -> float | None:
    last = (select(Episode.episode_return).where(Episode.run_id == run_id)
            .order_by(Episode.index.desc()).limit(n).subquery())
    value = s.scalar(select(func.avg(last.c.episode_return)))
    return None if value is None else float(value)


def mean_of_last(db: SessionOrEngine, run_id: int, n: int = SMOOTHING_EPISODES) -> float | None:
    """Mean return of the run's last ``n`` episodes (the run's smoothed return for the
    default ``n``, which is also kept on its row); reads ``n`` rows."""
    with session_for(db) as s:
        return _smoothed(s, run_id, n)


def steps_to_threshold(db: SessionOrEngine, run_id: int, threshold: float,
                       window: int = SMOOTHING_EPISODES) -> int | None:
    """The run's step counter at the end of the first episode where the rolling mean of
    the last ``window`` returns (fewer at the start) reaches ``threshold``; None if never.
    Computed in SQL with a window function: one number comes back, not the episodes."""
    rolling = func.avg(Episode.episode_return).over(
        order_by=Episode.index, rows=(-(window - 1), 0))
    q = (select((Episode.global_step + Episode.length).label("end"), rolling.label("mean"))
         .where(Episode.run_id == run_id).subquery())
    with session_for(db) as s:
        value = s.scalar(select(q.c.end).where(q.c.mean >= threshold).order_by(q.c.end)
                         .limit(1))
    return None if value is None else int(value)


def refresh_run_stats(db: SessionOrEngine, run_id: int) -> None:
    """Recompute a run's statistics columns from its stored episodes."""
    with session_for(db) as s:
        n, steps, wall, best = s.execute(
            select(func.count(), func.max(Episode.global_step + Episode.length),
                   func.sum(Episode.wall_s), func.max(Episode.episode_return))
            .where(Episode.run_id == run_id)).one()
        last = s.scalar(select(Episode.episode_return).where(Episode.run_id == run_id)
                        .order_by(Episode.index.desc()).limit(1))
        s.execute(update(Run).where(Run.id == run_id).values(
            n_episodes=int(n or 0), episode_steps=int(steps or 0), episode_wall_s=float(wall or 0),
            best_return=best, last_return=last, smoothed_return=_smoothed(s, run_id)))


def record_episode(db: SessionOrEngine, run_id: int, ep: EpisodeRecord) -> None:
    """Store one episode and update the run's statistics. Episodes of the run with index
    >= ``ep.index`` are replaced: a resumed trainer re-running episodes after its
    checkpoint overwrites them."""
    with session_for(db) as s:
        replaced = s.execute(
            delete(Episode).where(Episode.run_id == run_id, Episode.index >= ep.index))
        s.add(Episode(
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
            lead_in_steps=int(ep.lead_in_steps),
            speed_limit_kmh=None if ep.speed_limit_kmh is None else float(ep.speed_limit_kmh),
        ))
        s.flush()
        if replaced.rowcount:  # type: ignore[attr-defined]
            refresh_run_stats(s, run_id)
            return
        ret, end = float(ep.episode_return), ep.global_step + ep.length
        # case(): a portable max (SQLite's max(a, b) is PostgreSQL's greatest(a, b))
        s.execute(update(Run).where(Run.id == run_id).values(
            n_episodes=Run.n_episodes + 1,
            episode_steps=case((Run.episode_steps > end, Run.episode_steps), else_=end),
            episode_wall_s=Run.episode_wall_s + float(ep.wall_s),
            last_return=ret,
            best_return=case((Run.best_return > ret, Run.best_return), else_=ret),
            smoothed_return=_smoothed(s, run_id),
        ))


def delete_episodes_from(db: SessionOrEngine, run_id: int, first_index: int = 0) -> int:
    """Delete the run's episodes with index >= ``first_index``; returns how many."""
    with session_for(db) as s:
        res = s.execute(
            delete(Episode).where(Episode.run_id == run_id, Episode.index >= first_index))
        n = int(res.rowcount or 0)  # type: ignore[attr-defined]
        if n:
            refresh_run_stats(s, run_id)
        return n


def episodes_frame(db: SessionOrEngine, run_ids: Sequence[int],
                   columns: Sequence[str] = EPISODE_COLUMNS) -> pd.DataFrame:
    """Episodes of ``run_ids`` as a DataFrame (one row per episode, ordered by run and
    index), with only ``columns`` (a subset of ``EPISODE_COLUMNS``) read from the database."""
    import pandas as pd

    bad = [c for c in columns if c not in EPISODE_COLUMNS]
    if bad:
        raise ValueError(f"episodes_frame: unknown columns {bad}; allowed: "
                         f"{', '.join(EPISODE_COLUMNS)}")
    attrs = [getattr(Episode, c) for c in columns]
    with session_for(db) as s:
        rows = s.execute(select(*attrs).where(Episode.run_id.in_(list(run_ids)))
                         .order_by(Episode.run_id, Episode.index)).all()
    return pd.DataFrame(rows, columns=list(columns))


def returns_downsampled(db: SessionOrEngine, run_id: int, buckets: int) -> list[float]:
    """The run's episode returns averaged over ``buckets`` consecutive groups, as
    ``numpy.array_split`` groups them (the first ``n % buckets`` groups one longer), or
    all returns when there are at most ``buckets``. Computed in SQL: the database sends
    ``buckets`` numbers, not the episodes."""
    with session_for(db) as s:
        n = int(s.scalar(select(Run.n_episodes).where(Run.id == run_id)) or 0)
        if n == 0:
            return []
        k = min(buckets, n)
        q, r = divmod(n, k)
        i = Episode.index
        group = case((i < r * (q + 1), i // (q + 1)), else_=r + (i - r * (q + 1)) // q)
        rows = s.execute(select(func.avg(Episode.episode_return))
                         .where(Episode.run_id == run_id)
                         .group_by(group).order_by(group)).all()
    return [float(v) for (v,) in rows]


def best_laps(db: SessionOrEngine, run_id: int) -> dict[str, float]:
    """Best completed lap per track over the run's training episodes (track -> seconds)."""
    with session_for(db) as s:
        rows = s.execute(select(Episode.track, func.min(Episode.best_lap_s))
                         .where(Episode.run_id == run_id, Episode.best_lap_s.is_not(None))
                         .group_by(Episode.track).order_by(Episode.track)).all()
    return {str(t): float(v) for t, v in rows}
