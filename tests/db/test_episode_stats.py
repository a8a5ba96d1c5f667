"""The per-run episode statistics on the runs row, and the reads that fetch only what a
command shows, agree with computing the same numbers from every episode."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from torcs_lab import db
from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EpisodeRecord
from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db.models import Experiment, Run

REPO = Path(__file__).parents[2]
SNAPSHOT = REPO / "results" / "odd-vs-even" / "torcs-lab.db"  # real runs, schema 0002


def _expected(engine, run_id: int) -> dict[str, object]:  # type: ignore[no-untyped-def]
    ep = db.episodes_frame(engine, [run_id])
    ret = ep["episode_return"]
    return {
        "n_episodes": len(ep),
        "episode_steps": int((ep["global_step"] + ep["length"]).max()) if len(ep) else 0,
        "episode_wall_s": float(ep["wall_s"].sum()),
        "last_return": float(ret.iloc[-1]) if len(ep) else None,
        "best_return": float(ret.max()) if len(ep) else None,
        "smoothed_return": float(ret.tail(SMOOTHING_EPISODES).mean()) if len(ep) else None,
    }


def _stats(info: db.RunInfo) -> dict[str, object]:
    return {k: getattr(info, k) for k in ("n_episodes", "episode_steps", "episode_wall_s",
                                          "last_return", "best_return", "smoothed_return")}


def _assert_close(got: dict[str, object], want: dict[str, object]) -> None:
    assert got.keys() == want.keys()
    for k in got:
        if want[k] is None:
            assert got[k] is None, k
        else:
            assert got[k] == pytest.approx(want[k], rel=1e-9), k


@pytest.fixture
def snapshot(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A copy of the committed odd-vs-even database (4 real runs, 470 episodes), migrated."""
    path = tmp_path / "ove.db"
    shutil.copy(SNAPSHOT, path)
    return db.open_engine(f"sqlite:///{path}")


def test_migration_backfills_the_statistics_of_real_runs(snapshot) -> None:  # type: ignore[no-untyped-def]
    runs = db.list_runs(snapshot)
    assert len(runs) == 4 and sum(r.n_episodes for r in runs) == 470
    for r in runs:
        _assert_close(_stats(r), _expected(snapshot, r.id))


def _episode(i: int, ret: float, step: int, length: int = 100) -> EpisodeRecord:
    return EpisodeRecord(index=i, global_step=step, track="g-track-1", episode_return=ret,
                         length=length, termination="time_limit", distance_m=10.0, laps=0,
                         best_lap_s=None if i % 3 else 40.0 + i, mean_speed_kmh=50.0,
                         damage=0.0, wall_s=0.5)


def _new_run(engine) -> int:  # type: ignore[no-untyped-def]
    with db.session_scope(engine) as s:
        exp = Experiment(name="e", description="")
        s.add(exp)
        s.flush()
        cfg = RunConfig()
        run = Run(experiment_id=exp.id, variant="v", seed=0, status="running",
                  config=cfg.model_dump(mode="json"), config_hash=cfg.config_hash(),
                  steps=cfg.steps)
        s.add(run)
        s.flush()
        return run.id


def test_writer_keeps_statistics_current_through_replacement(tmp_path: Path) -> None:
    engine = db.open_engine(f"sqlite:///{tmp_path / 't.db'}")
    rid = _new_run(engine)
    assert _stats(db.get_run(engine, rid))["n_episodes"] == 0
    rng = np.random.default_rng(0)
    for i in range(45):
        db.record_episode(engine, rid, _episode(i, float(rng.normal(100, 50)), i * 100))
        if i in (0, 7, 44):
            _assert_close(_stats(db.get_run(engine, rid)), _expected(engine, rid))
    # a resumed trainer re-records from episode 30: later episodes are replaced
    db.record_episode(engine, rid, _episode(30, -5.0, 3000, length=40))
    _assert_close(_stats(db.get_run(engine, rid)), _expected(engine, rid))
    assert db.get_run(engine, rid).n_episodes == 31
    db.delete_episodes_from(engine, rid, 10)
    _assert_close(_stats(db.get_run(engine, rid)), _expected(engine, rid))
    db.delete_episodes_from(engine, rid, 0)
    _assert_close(_stats(db.get_run(engine, rid)), _expected(engine, rid))


@pytest.mark.parametrize("buckets", [1, 7, 60, 1000])
def test_downsampled_returns_equal_numpy_array_split(snapshot, buckets: int) -> None:  # type: ignore[no-untyped-def]
    for r in db.list_runs(snapshot):
        ret = db.episodes_frame(snapshot, [r.id])["episode_return"].to_numpy()
        want = [float(b.mean()) for b in np.array_split(ret, min(buckets, len(ret)))]
        got = db.returns_downsampled(snapshot, r.id, buckets)
        assert got == pytest.approx(want, rel=1e-9)


def test_best_laps_and_column_selection(snapshot) -> None:  # type: ignore[no-untyped-def]
    with snapshot.connect() as c:
        rid = c.scalar(select(Run.id).order_by(Run.id).limit(1))
    ep = db.episodes_frame(snapshot, [rid])
    want = ep.dropna(subset=["best_lap_s"]).groupby("track")["best_lap_s"].min().to_dict()
    assert db.best_laps(snapshot, rid) == pytest.approx(want)
    two = db.episodes_frame(snapshot, [rid], columns=("index", "episode_return"))
    assert list(two.columns) == ["index", "episode_return"] and len(two) == len(ep)
    with pytest.raises(ValueError, match="unknown columns"):
        db.episodes_frame(snapshot, [rid], columns=("nope",))


def test_downgrade_below_the_statistics_keeps_every_episode(snapshot) -> None:  # type: ignore[no-untyped-def]
    """0003 adds columns with ALTER TABLE: no table rebuild, which on SQLite would cascade
    into the episodes (foreign keys are on) and delete them."""
    from sqlalchemy import func

    from torcs_lab.db.engine import downgrade, upgrade
    from torcs_lab.db.models import Episode

    def count() -> int:
        with snapshot.connect() as c:
            return int(c.scalar(select(func.count()).select_from(Episode.__table__)))

    assert count() == 470
    downgrade(snapshot, "0002")
    assert count() == 470
    upgrade(snapshot)
    assert count() == 470 and sum(r.n_episodes for r in db.list_runs(snapshot)) == 470


def test_lead_in_steps_are_kept_per_episode_and_summed(tmp_path: Path) -> None:
    """random_start's lead-ins: each episode's count stored, the run's summed; episodes
    recorded before migration 0007 (NULL) are counted as unknown, not as 0 steps."""
    from dataclasses import replace

    from sqlalchemy import update

    from torcs_lab.common.records import LeadInSteps
    from torcs_lab.db.models import Episode

    engine = db.open_engine(f"sqlite:///{tmp_path / 't.db'}")
    rid = _new_run(engine)
    for i, lead in enumerate([0, 120, 0, 4_000, 35]):
        db.record_episode(engine, rid, replace(_episode(i, 1.0, i * 100), lead_in_steps=lead))
    assert db.episodes_frame(engine, [rid], columns=["lead_in_steps"])["lead_in_steps"] \
        .tolist() == [0, 120, 0, 4_000, 35]
    assert db.lead_in_steps(engine, rid) == LeadInSteps(steps=4_155, episodes=3, unknown=0)
    with engine.begin() as c:  # as an older torcs-lab left them
        c.execute(update(Episode).where(Episode.index < 2).values(lead_in_steps=None))
    assert db.lead_in_steps(engine, rid) == LeadInSteps(steps=4_035, episodes=2, unknown=2)
    assert db.lead_in_steps(engine, rid + 1) == LeadInSteps(0, 0, 0)  # no episodes
