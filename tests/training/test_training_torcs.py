"""The training loop, evaluation and baselines on the real TORCS, with real SQLite.

Training goes through the runner's real RunContext (torcs_lab.experiments.runner.
DbRunContext); the stop half-way is the runner's own StopFlag, set after two episodes.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from torcs_lab import db as dbapi
from torcs_lab.cli import app
from torcs_lab.common.config import RunConfig
from torcs_lab.experiments.context import DbRunContext, StopFlag
from torcs_lab.experiments.folders import prepare_start
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.experiments.queue import claim_next, queue_runs
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.trainer import DDPGTrainer

pytestmark = pytest.mark.torcs

STEPS = 420


class _StopAfter(DbRunContext):
    """The runner's context; its stop flag is raised once ``n`` episodes are stored."""

    def __init__(self, *args: object, n: int, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self._n = n

    def record_episode(self, episode):  # noqa: ANN001, ANN201
        super().record_episode(episode)
        if self.episodes >= self._n:
            self._stop.set()


def _context(engine, run_id: int, cdir: Path, resume: bool, stop_after: int | None):  # noqa: ANN001, ANN202
    args = (engine, run_id, "test-worker", cdir, resume, StopFlag(), None, 3600.0)
    if stop_after is None:
        return DbRunContext(*args)
    return _StopAfter(*args, n=stop_after)


def test_train_stop_resume_then_evaluate(torcs_robot: None, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TORCS_LAB_RESULTS", str(tmp_path / "results"))
    url = f"sqlite:///{tmp_path / 'torcs-lab.db'}"
    engine = dbapi.open_engine(url)
    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1", "forza"], "eval_tracks": ["g-track-2"], "steps": STEPS,
        "episode": {"kind": "growing", "start": 100, "increment": 20},
        "agent": {"warmup_steps": 100, "buffer_size": 5000}, "checkpoint_every": 1,
    })
    run_id = queue_runs(engine, [PlannedRun("test-train", "base", 0, cfg)]).queued[0]
    assert claim_next(engine, "test-worker", run_ids=[run_id]) == run_id
    cdir = prepare_start(engine, run_id, resume=False)

    ctx = _context(engine, run_id, cdir, False, stop_after=2)
    ctx.start()
    try:
        DDPGTrainer().train(cfg, ctx)
    finally:
        ctx.close()
    eps = dbapi.episodes_frame(engine, [run_id])
    assert list(eps["index"]) == [0, 1]
    assert set(eps["track"]) <= {"g-track-1", "forza"}
    state = ckpt.load_state(cdir)
    assert state.episode == 2 and state.global_step == int(eps["length"].sum())
    assert (cdir / "latest.pt").is_file() and (cdir / "best.pt").is_file()
    # episodes run to the growing limit (100, 120) unless a termination rule ended them
    for length, k, why in zip(eps["length"], eps["index"], eps["termination"], strict=True):
        assert length == 100 + 20 * k or why in ("turned", "race_end")
    assert (eps["wall_s"] > 0).all() and (eps["distance_m"] > -50).all()

    ctx = _context(engine, run_id, cdir, True, stop_after=None)
    ctx.start()
    try:
        DDPGTrainer().train(cfg, ctx)
    finally:
        ctx.close()
    eps = dbapi.episodes_frame(engine, [run_id])
    assert list(eps["index"]) == list(range(len(eps)))
    assert int(eps["length"].sum()) == STEPS
    assert int(eps["global_step"].iloc[2]) == state.global_step  # the counter carried on
    assert ckpt.load_state(cdir).finished

    res = CliRunner().invoke(app, ["evaluate", f"run{run_id}", "--laps", "1", "--db", url,
                                   "--checkpoint", "latest"])
    assert res.exit_code == 0, res.output
    ev = dbapi.evaluations_frame(engine, [run_id])
    assert list(ev["track"]) == ["g-track-2"]  # the run's held-out eval_tracks
    row = ev.iloc[0]
    assert row["checkpoint"].endswith("latest.pt")
    assert 0 <= row["laps"] <= 1 and row["distance_before_offroad_m"] >= -1.0
    assert len(row["lap_times_s"]) == row["laps"]
    assert (tmp_path / "results" / "figures" / "eval-test-train.png").is_file()
    assert "g-track-2" in res.output


def test_evaluation_drive_with_a_known_driver(torcs_robot: None) -> None:
    """drive() with the env's scripted controller (a driver known to finish g-track-1)."""
    from torcs_lab.torcs.controllers import scripted_action
    from torcs_lab.torcs.env import TorcsEnv
    from torcs_lab.training.evaluate import drive

    class _Raw:  # hands the controller the SCR dict instead of a vector
        def build(self, obs):  # noqa: ANN001, ANN202
            return obs

    env = TorcsEnv("g-track-1")
    try:
        r = drive(env, lambda o: scripted_action(o, 100.0), _Raw(), "g-track-1", 1,
                  control_hz=50.0)
    finally:
        env.close()
    assert r.end == "laps_done" and r.record.laps == 1 and r.record.offroad_count == 0
    # one lap of g-track-1 (about 2 km) from a standing start at <= 100 km/h
    assert 1900 < r.record.distance_before_offroad_m < 2300
    assert 70 < r.record.lap_times_s[0] < 110


def test_baseline_cli_stores_lap_times(torcs_install: None, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'b.db'}"
    res = CliRunner().invoke(app, ["baseline", "--driver", "berniw,damned", "--tracks",
                                   "g-track-1", "--laps", "2", "--db", url])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["baseline", "--driver", "inferno", "--tracks", "g-track-1",
                                   "--own-car", "--db", url])
    assert res.exit_code == 0, res.output
    engine = dbapi.open_engine(url)
    rows = {(b.driver, b.car): b for b in dbapi.baselines(engine, track="g-track-1")}
    assert set(rows) == {("berniw", "car1-trb1"), ("damned", "car1-trb1"),
                         ("inferno", "car1-ow1")}
    for b in rows.values():
        assert b.laps == 2 and len(b.lap_times_s) == 2
        assert b.best_lap_s == pytest.approx(min(b.lap_times_s), abs=0.02)  # log: 0.01 s
        assert b.lap_times_s[0] > b.lap_times_s[1]  # the first lap has the standing start
    # inferno in its own car: the notes measured 32.75 s for the best of 2 laps
    assert rows[("inferno", "car1-ow1")].best_lap_s == pytest.approx(32.75, abs=0.5)
    assert 35.0 < rows[("berniw", "car1-trb1")].best_lap_s < 50.0
    assert dbapi.best_baseline_lap(engine, "g-track-1", "car1-trb1")[1] == pytest.approx(
        min(rows[("berniw", "car1-trb1")].best_lap_s, rows[("damned", "car1-trb1")].best_lap_s))


def test_same_seed_same_episodes_even_across_a_resume(torcs_robot: None, tmp_path: Path) -> None:
    """TORCS and the CPU agent are deterministic: a run stopped and resumed from its
    checkpoint gives exactly the episodes of an uninterrupted run with the same seed."""
    from torcs_lab.training.context import LocalRunContext

    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1", "forza"], "steps": 300, "seed": 7,
        "episode": {"max_steps": 100}, "agent": {"warmup_steps": 50},
    })
    whole = LocalRunContext(checkpoint_dir=tmp_path / "whole")
    DDPGTrainer().train(cfg, whole)
    first = LocalRunContext(checkpoint_dir=tmp_path / "split", stop_after_episodes=1)
    DDPGTrainer().train(cfg, first)
    rest = LocalRunContext(checkpoint_dir=tmp_path / "split", resume=True)
    DDPGTrainer().train(cfg, rest)

    def key(e):  # noqa: ANN001, ANN202
        return (e.index, e.global_step, e.track, e.length, e.termination, e.episode_return)

    assert [key(e) for e in first.episodes + rest.episodes] == [key(e) for e in whole.episodes]
