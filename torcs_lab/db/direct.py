"""The reads of ``runs`` and ``show`` on a SQLite file, through the standard library.

``runs`` and ``show`` answer from the runs row and a few aggregates: milliseconds of
SQL at any size. What they used to spend their time on was start-up, and most of it was
importing SQLAlchemy and its ORM (~0.3 s of a 0.8 s ``runs`` at 1,000,000 episodes on a
2-core Xeon). So on a SQLite database already at the migrations' head, these two
commands read through ``sqlite3`` here, with the same queries the ORM functions make
(``torcs_lab.db.api``, ``.episodes``, ``.results``; tests hold the two to the same
answers on real databases). Anything else (PostgreSQL, a file that needs a migration,
that is not there, or that sqlite3 cannot read) is ``None`` from :meth:`DirectReader.open`,
and the command takes the usual way in (``open_engine``: migrations, one-line errors).

:class:`EngineReads` is the same interface over an SQLAlchemy engine, for the callers
(``compare``, tests) that already have one.
"""

from __future__ import annotations

import json
import sqlite3
from datetime import datetime
from pathlib import Path
from typing import Any

from torcs_lab.common.records import EvaluationRecord, LeadInSteps
from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db.location import connect_sqlite_readonly, heads_from_files, resolve_db_url
from torcs_lab.db.runinfo import RunInfo, RunNotFoundError, parse_run_ref, run_name

_SQLITE = "sqlite:///"
# the columns of RunInfo, in its order (experiment from the join)
_RUN_COLUMNS = ("r.id", "e.name", "r.variant", "r.seed", "r.status", "r.config",
                "r.config_hash", "r.steps", "r.steps_done", "r.note", "r.checkpoint_dir",
                "r.created", "r.started", "r.finished", "r.heartbeat", "r.attempts",
                "r.worker_id", "r.host", "r.git_commit", "r.git_dirty", "r.error",
                "r.n_episodes", "r.episode_steps", "r.episode_wall_s", "r.last_return",
                "r.best_return", "r.smoothed_return")
_RUNS = (f"SELECT {', '.join(_RUN_COLUMNS)} FROM runs r "
         "JOIN experiments e ON r.experiment_id = e.id")


def plain_sqlite_file(url: str) -> Path | None:
    """The file of a plain ``sqlite:///PATH`` URL (no query, no ``file:`` URI, not in
    memory); None for anything else, which the direct reader leaves to SQLAlchemy."""
    if not url.startswith(_SQLITE) or "?" in url:
        return None
    path = url[len(_SQLITE):]
    if not path or path == ":memory:" or path.startswith("file:"):
        return None
    return Path(path)


def _datetime(value: Any) -> datetime | None:
    # SQLAlchemy keeps SQLite DateTime as ISO text ("2026-12-16 18:53:42.123456")
    if value is None or isinstance(value, datetime):
        return value
    return datetime.fromisoformat(str(value))


def _json(value: Any) -> Any:
    return json.loads(value) if isinstance(value, str | bytes) else value


def _run_info(row: tuple[Any, ...]) -> RunInfo:
    (rid, experiment, variant, seed, status, config, config_hash, steps, steps_done, note,
     checkpoint_dir, created, started, finished, heartbeat, attempts, worker_id, host,
     git_commit, git_dirty, error, n_episodes, episode_steps, episode_wall_s, last_return,
     best_return, smoothed_return) = row
    return RunInfo(
        id=rid, name=run_name(rid), experiment=experiment, variant=variant, seed=seed,
        status=status, config_data=_json(config), config_hash=config_hash, steps=steps,
        steps_done=steps_done, note=note,
        checkpoint_dir=Path(checkpoint_dir) if checkpoint_dir else None,
        created=_datetime(created), started=_datetime(started),  # type: ignore[arg-type]
        finished=_datetime(finished), heartbeat=_datetime(heartbeat), attempts=attempts,
        worker_id=worker_id, host=host, git_commit=git_commit,
        git_dirty=None if git_dirty is None else bool(git_dirty), error=error,
        n_episodes=n_episodes or 0, episode_steps=episode_steps or 0,
        episode_wall_s=episode_wall_s or 0.0, last_return=last_return,
        best_return=best_return, smoothed_return=smoothed_return)


class DirectReader:
    """A read-only sqlite3 connection to a results database at the migrations' head."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self.conn = conn
        self.path = path

    @classmethod
    def open(cls, db: str | None) -> DirectReader | None:
        """The direct reader of ``db`` (as ``--db`` takes it), or None where the usual
        way in must answer (see the module docstring)."""
        path = plain_sqlite_file(resolve_db_url(db))
        heads = heads_from_files()
        if path is None or heads is None or not path.is_file():
            return None
        try:
            conn = connect_sqlite_readonly(path)
        except (sqlite3.Error, OSError):
            return None
        try:
            stored = tuple(sorted(v for (v,) in conn.execute(
                "SELECT version_num FROM alembic_version")))
        except sqlite3.Error:
            stored = ()
        if stored != heads:
            conn.close()
            return None
        return cls(conn, path)

    def close(self) -> None:
        self.conn.close()

    def _rows(self, sql: str, *params: Any) -> list[tuple[Any, ...]]:
        return self.conn.execute(sql, params).fetchall()

    def list_runs(self, *, experiment: str | None = None, status: str | None = None,
                  variant: str | None = None) -> list[RunInfo]:
        """As ``torcs_lab.db.list_runs``."""
        where, params = [], []
        for column, value in (("e.name", experiment), ("r.status", status),
                              ("r.variant", variant)):
            if value:
                where.append(f"{column} = ?")
                params.append(value)
        sql = _RUNS + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY r.id"
        return [_run_info(r) for r in self._rows(sql, *params)]

    def get_run(self, ref: str | int) -> RunInfo:
        """As ``torcs_lab.db.get_run``."""
        run_id = parse_run_ref(ref)
        rows = self._rows(_RUNS + " WHERE r.id = ?", run_id)
        if not rows:
            raise RunNotFoundError(f"no run {run_name(run_id)} in the database")
        return _run_info(rows[0])

    def mean_of_last(self, run_id: int, n: int = SMOOTHING_EPISODES) -> float | None:
        """As ``torcs_lab.db.mean_of_last``."""
        ((value,),) = self._rows(
            "SELECT avg(episode_return) FROM (SELECT episode_return FROM episodes "
            "WHERE run_id = ? ORDER BY episode_index DESC LIMIT ?)", run_id, n)
        return None if value is None else float(value)

    def returns_downsampled(self, run_id: int, buckets: int) -> list[float]:
        """As ``torcs_lab.db.returns_downsampled`` (the same grouping, in SQL)."""
        rows = self._rows("SELECT n_episodes FROM runs WHERE id = ?", run_id)
        n = int(rows[0][0] or 0) if rows else 0
        if n == 0:
            return []
        k = min(buckets, n)
        q, r = divmod(n, k)
        group = (f"CASE WHEN episode_index < {r * (q + 1)} THEN episode_index / {q + 1} "
                 f"ELSE {r} + (episode_index - {r * (q + 1)}) / {q} END")
        return [float(v) for (v,) in self._rows(
            f"SELECT avg(episode_return) FROM episodes WHERE run_id = ? "
            f"GROUP BY {group} ORDER BY {group}", run_id)]

    def best_laps(self, run_id: int) -> dict[str, float]:
        """As ``torcs_lab.db.best_laps``."""
        return {str(t): float(v) for t, v in self._rows(
            "SELECT track, min(best_lap_s) FROM episodes WHERE run_id = ? AND best_lap_s "
            "IS NOT NULL GROUP BY track ORDER BY track", run_id)}

    def lead_in_steps(self, run_id: int) -> LeadInSteps:
        """As ``torcs_lab.db.lead_in_steps``."""
        total, episodes, unknown = self._rows(
            "SELECT coalesce(sum(lead_in_steps), 0), coalesce(sum(lead_in_steps > 0), 0), "
            "coalesce(sum(lead_in_steps IS NULL), 0) FROM episodes WHERE run_id = ?",
            run_id)[0]
        return LeadInSteps(int(total), int(episodes), int(unknown))

    def speed_limits(self, run_id: int) -> list[tuple[int, int, float | None]]:
        """As ``torcs_lab.db.speed_limits``."""
        return [(int(k), int(at), None if v is None else float(v)) for k, at, v in self._rows(
            "SELECT episode_index, global_step, speed_limit_kmh FROM episodes "
            "WHERE run_id = ? ORDER BY episode_index", run_id)]

    def best_baseline_lap(self, track: str, car: str | None = None) -> tuple[str, float] | None:
        """As ``torcs_lab.db.best_baseline_lap`` (ties: the newest row, as there)."""
        sql = "SELECT driver, best_lap_s FROM baselines WHERE best_lap_s IS NOT NULL"
        params: list[Any] = []
        if track:
            sql += " AND track = ?"
            params.append(track)
        if car:
            sql += " AND car = ?"
            params.append(car)
        rows = self._rows(sql + " ORDER BY best_lap_s, id DESC LIMIT 1", *params)
        return (str(rows[0][0]), float(rows[0][1])) if rows else None

    def evaluations_of(self, run_id: int) -> list[EvaluationRecord]:
        """As ``torcs_lab.db.evaluations_of``."""
        return [EvaluationRecord(checkpoint=c, track=t, laps=laps,
                                 distance_before_offroad_m=d, lap_times_s=list(_json(times)),
                                 offroad_count=off, damage=dmg, step=step)
                for c, t, laps, d, times, off, dmg, step in self._rows(
                    "SELECT checkpoint, track, laps, distance_before_offroad_m, lap_times_s, "
                    "offroad_count, damage, step FROM evaluations WHERE run_id = ? "
                    "ORDER BY id", run_id)]


class EngineReads:
    """:class:`DirectReader`'s interface over an SQLAlchemy engine (or session): the ORM
    functions of ``torcs_lab.db``."""

    def __init__(self, db: Any) -> None:
        self.db = db

    def list_runs(self, **filters: Any) -> list[RunInfo]:
        from torcs_lab.db.api import list_runs

        return list_runs(self.db, **filters)

    def get_run(self, ref: str | int) -> RunInfo:
        from torcs_lab.db.api import get_run

        return get_run(self.db, ref)

    def mean_of_last(self, run_id: int, n: int = SMOOTHING_EPISODES) -> float | None:
        from torcs_lab.db.episodes import mean_of_last

        return mean_of_last(self.db, run_id, n)

    def returns_downsampled(self, run_id: int, buckets: int) -> list[float]:
        from torcs_lab.db.episodes import returns_downsampled

        return returns_downsampled(self.db, run_id, buckets)

    def best_laps(self, run_id: int) -> dict[str, float]:
        from torcs_lab.db.episodes import best_laps

        return best_laps(self.db, run_id)

    def lead_in_steps(self, run_id: int) -> LeadInSteps:
        from torcs_lab.db.episodes import lead_in_steps

        return lead_in_steps(self.db, run_id)

    def speed_limits(self, run_id: int) -> list[tuple[int, int, float | None]]:
        from torcs_lab.db.episodes import speed_limits

        return speed_limits(self.db, run_id)

    def best_baseline_lap(self, track: str, car: str | None = None) -> tuple[str, float] | None:
        from torcs_lab.db.results import best_baseline_lap

        return best_baseline_lap(self.db, track, car)

    def evaluations_of(self, run_id: int) -> list[EvaluationRecord]:
        from torcs_lab.db.results import evaluations_of

        return evaluations_of(self.db, run_id)


def reads_of(db: Any) -> DirectReader | EngineReads:
    """The reads of ``db``: a :class:`DirectReader` as it is, anything else (an engine,
    a session) through the ORM functions."""
    return db if isinstance(db, DirectReader | EngineReads) else EngineReads(db)
