"""``torcs-lab lap``, and the telemetry ``baseline`` stores (real TORCS, real SQLite)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from torcs_lab.common.config import RunConfig
from torcs_lab.db import open_engine
from torcs_lab.db import telemetry as T

sys.path.insert(0, str(Path(__file__).parents[1] / "cli"))
from cli_helpers import invoke  # noqa: E402

pytestmark = pytest.mark.torcs


@pytest.fixture(scope="module")
def agent_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A (barely) trained agent exported to an agent file."""
    from torcs_lab.training import checkpoints as ckpt
    from torcs_lab.training.agent_file import export_agent
    from torcs_lab.training.context import LocalRunContext
    from torcs_lab.training.trainer import DDPGTrainer

    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": 300, "seed": 1, "episode": {"max_steps": 150},
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000}})
    d = tmp_path_factory.mktemp("run")
    DDPGTrainer(device="cpu").train(cfg, LocalRunContext(checkpoint_dir=d))
    return export_agent(ckpt.agent_path(d, ckpt.LATEST), cfg, d / "tiny.pt", source="test")


def test_lap_agent_vs_berniw(torcs_robot: None, agent_file: Path, tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    db = f"sqlite:///{tmp_path / 't.db'}"
    res = invoke("lap", "--agent", str(agent_file), "--track", "g-track-2", "--vs", "berniw",
                 "-o", "lap.png", "--animate", "lap.gif", "--speedup", "16", "--db", db)
    out = res.output
    assert "tiny: " in out and "driven now" in out
    assert "berniw: raced now, stored" in out
    assert "figure: lap.png" in out and "animation: lap.gif" in out
    assert (tmp_path / "lap.png").stat().st_size > 30_000
    assert (tmp_path / "lap.gif").stat().st_size > 10_000
    # berniw's race is stored (baseline + telemetry): the next figure reads it back
    engine = open_engine(db)
    info = T.find_telemetry(engine, track="g-track-2", driver="berniw")
    assert info is not None and info.laps >= 1 and info.baseline_id is not None
    res = invoke("lap", "--agent", str(agent_file), "--track", "g-track-2", "--vs", "berniw",
                 "--db", db)
    assert f"berniw: stored (telemetry {info.id}" in res.output
    assert (tmp_path / "results" / "figures" / "lap-tiny-g-track-2-vs-berniw.png").is_file()


def _run_with_stored_drive(db: str, drive: object, track: str) -> int:
    """A run row with one evaluation on ``track`` and that drive's telemetry."""
    from torcs_lab.db import record_evaluation
    from torcs_lab.db.models import Experiment, Run
    from torcs_lab.training.laps import store_drive_telemetry

    engine = open_engine(db)
    cfg = RunConfig.model_validate({"tracks": ["g-track-1"], "steps": 1000})
    from sqlalchemy.orm import Session

    with Session(engine) as s:
        exp = Experiment(name="t", description="")
        s.add(exp)
        s.flush()
        run = Run(experiment_id=exp.id, variant="v", seed=0, status="done",
                  config=cfg.model_dump(mode="json"), config_hash=cfg.config_hash(),
                  steps=1000)
        s.add(run)
        s.commit()
        run_id = run.id
    eid = record_evaluation(engine, run_id, drive.record)
    assert store_drive_telemetry(engine, drive, driver=f"run{run_id}", car=cfg.car, hz=50.0,
                                 evaluation_id=eid) is not None
    return run_id


def test_lap_run_from_its_stored_evaluation(torcs_robot: None, scripted_drive: object,
                                            tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    db = f"sqlite:///{tmp_path / 't.db'}"
    run_id = _run_with_stored_drive(db, scripted_drive, "g-track-1")
    res = invoke("lap", "--run", f"run{run_id}", "--track", "g-track-1", "--vs", "inferno",
                 "-o", "lap.pdf", "--db", db)
    out = res.output
    assert f"run{run_id}: stored (telemetry" in out
    assert f"lap 1: run{run_id} " in out and " s" in out and "behind" in out
    assert (tmp_path / "lap.pdf").stat().st_size > 30_000
    # no lap 2 stored and no checkpoint to drive: one line says so
    res = invoke("lap", "--run", f"run{run_id}", "--track", "g-track-1", "--lap", "2",
                 "--db", db, code=2)
    assert "error" in res.output


@pytest.mark.parametrize("args", [
    ("--track", "g-track-2"),  # neither --run nor --agent
    ("--run", "run1", "--agent", "x.pt", "--track", "g-track-2"),
    ("--agent", "missing.pt", "--track", "g-track-2"),
    ("--run", "run1", "--track", "no-such-track"),
    ("--run", "run1", "--track", "g-track-2", "-o", "lap.jpg"),
    ("--run", "run1", "--track", "g-track-2", "--animate", "lap.avi"),
])
def test_lap_usage_errors(torcs_robot: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                          args: tuple[str, ...]) -> None:
    monkeypatch.chdir(tmp_path)
    res = invoke("lap", *args, "--db", f"sqlite:///{tmp_path / 't.db'}", code=2)
    assert "error" in res.output.lower()


def test_lap_vs_unknown_driver(torcs_robot: None, agent_file: Path, tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = invoke("lap", "--agent", str(agent_file), "--track", "g-track-1", "--vs", "nobody",
                 "--db", f"sqlite:///{tmp_path / 't.db'}", code=2)
    assert "neither a built-in robot" in res.output and "berniw" in res.output


def test_baseline_stores_telemetry_and_no_stray_footnote(torcs_robot: None, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    db = f"sqlite:///{tmp_path / 't.db'}"
    res = invoke("baseline", "--driver", "berniw", "--tracks", "g-track-1", "--laps", "1",
                 "--db", db)
    assert "*" not in res.output and "pen.:" not in res.output  # nothing starred: no note
    ((_, driver, track, samples, laps, size),) = T.telemetry_sizes(open_engine(db))
    assert (driver, track, laps) == ("berniw", "g-track-1", 1) and samples > 1000
    invoke("baseline", "--driver", "berniw", "--tracks", "g-track-1", "--laps", "1",
           "--no-telemetry", "--db", db)
    assert len(T.telemetry_sizes(open_engine(db))) == 1
    # a robot put into another car is starred, and the note explains the star
    res = invoke("baseline", "--driver", "damned", "--tracks", "g-track-1", "--laps", "1",
                 "--no-telemetry", "--db", db)
    assert "car1-trb1*" in res.output and "* the robot has no driver in this car" in res.output
