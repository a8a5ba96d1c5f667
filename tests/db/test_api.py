"""The db API other commands use: runs by name, evaluations, baselines, episodes."""

from __future__ import annotations

from pathlib import Path

import pytest

from torcs_lab import db
from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EpisodeRecord, EvaluationRecord
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.experiments.queue import queue_runs


@pytest.fixture
def engine(tmp_path: Path):  # type: ignore[no-untyped-def]
    e = db.open_engine(f"sqlite:///{tmp_path / 'r.db'}")
    cfg = RunConfig(steps=1000, tracks=["g-track-1"], eval_tracks=["g-track-2"], seed=4)
    queue_runs(e, [PlannedRun("exp", "v", 4, cfg)])
    return e


def _ep(i: int, ret: float = 1.0) -> EpisodeRecord:
    return EpisodeRecord(
        index=i,
        global_step=i * 100,
        track="g-track-1",
        episode_return=ret,
        length=100,
        termination="time_limit",
        distance_m=50.0,
        laps=0,
        best_lap_s=None,
        mean_speed_kmh=30.0,
        damage=0.0,
        wall_s=0.1,
        reward_weights={"speed": 1.0, "lateral": 1.0, "center": 0.5},
    )


def test_run_by_name_config_and_checkpoint_dir(engine, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    assert db.parse_run_ref("run1") == db.parse_run_ref("1") == db.parse_run_ref(1) == 1
    with pytest.raises(ValueError, match="e.g. run12"):
        db.parse_run_ref("first")
    info = db.get_run(engine, "run1")
    assert (info.name, info.experiment, info.variant, info.seed, info.status) == (
        "run1",
        "exp",
        "v",
        4,
        "queued",
    )
    assert db.run_config(engine, "run1").eval_tracks == ["g-track-2"]
    cdir = db.run_checkpoint_dir(engine, "run1")  # runs/run<ID>-<UID12>: one run's own
    assert cdir.parent == (tmp_path / "runs").resolve() and cdir.name.startswith("run1-")
    with pytest.raises(db.RunNotFoundError, match="no run run9"):
        db.get_run(engine, "run9")


def test_record_evaluation(engine) -> None:  # type: ignore[no-untyped-def]
    rec = EvaluationRecord(
        checkpoint="/x/ckpt-100.pt",
        track="g-track-2",
        laps=2,
        distance_before_offroad_m=4100.0,
        lap_times_s=[80.5, 78.25],
        offroad_count=1,
        damage=12.0,
    )
    row_id = db.record_evaluation(engine, 1, rec)
    assert row_id == 1
    ev = db.evaluations_frame(engine, [1])
    assert ev.loc[0, "track"] == "g-track-2" and ev.loc[0, "best_lap_s"] == 78.25
    assert ev.loc[0, "lap_times_s"] == [80.5, 78.25] and ev.loc[0, "variant"] == "v"
    with pytest.raises(db.RunNotFoundError):
        db.record_evaluation(engine, 99, rec)


def test_baselines_and_best_lap(engine) -> None:  # type: ignore[no-untyped-def]
    db.record_baseline(
        engine,
        driver="inferno",
        track="g-track-1",
        car="car1-trb1",
        laps=2,
        lap_times_s=[70.0, 68.5],
    )
    db.record_baseline(
        engine, driver="bt", track="g-track-1", car="car1-trb1", laps=1, lap_times_s=[66.0]
    )
    db.record_baseline(engine, driver="bt", track="forza", car="car1-trb1", laps=1, lap_times_s=[])
    rows = db.baselines(engine, track="g-track-1")
    assert [(b.driver, b.best_lap_s) for b in rows] == [("bt", 66.0), ("inferno", 68.5)]
    assert db.best_baseline_lap(engine, "g-track-1") == ("bt", 66.0)
    assert db.best_baseline_lap(engine, "g-track-1", "other-car") is None
    assert db.best_baseline_lap(engine, "forza") is None


def test_record_episode_replaces_from_its_index(engine) -> None:  # type: ignore[no-untyped-def]
    for i in range(5):
        db.record_episode(engine, 1, _ep(i, ret=float(i)))
    # A trainer resumed from a checkpoint taken after episode 2 records episode 3 again.
    db.record_episode(engine, 1, _ep(3, ret=30.0))
    df = db.episodes_frame(engine, [1])
    assert df["index"].tolist() == [0, 1, 2, 3]
    assert df["episode_return"].tolist() == [0.0, 1.0, 2.0, 30.0]
    assert df.loc[0, "reward_weights"]["center"] == 0.5
    assert db.delete_episodes_from(engine, 1, 2) == 2
    assert db.episode_count(engine, 1) == 2


def test_session_callers_own_the_transaction(engine) -> None:  # type: ignore[no-untyped-def]
    with db.session_scope(engine) as s:
        db.record_baseline(s, driver="x", track="t", car="c", laps=1, lap_times_s=[1.0])
        assert len(db.baselines(s)) == 1
    assert len(db.baselines(engine)) == 1
