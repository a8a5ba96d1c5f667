"""Every experiment/results command through Typer's CliRunner, on a real SQLite file."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from torcs_lab import db
from torcs_lab.cli import app
from torcs_lab.common.records import EvaluationRecord

runner = CliRunner()
COMMANDS = ["run", "queue", "worker", "runs", "show", "compare", "report", "export", "cancel"]


def invoke(*args: str, code: int | None = 0):  # type: ignore[no-untyped-def]
    res = runner.invoke(app, list(args))
    if code is not None:
        assert res.exit_code == code, (res.output, res.exception)
    return res


@pytest.fixture
def filled(workdir: Path) -> Path:
    """Figure 3's four runs trained by the stand-in trainer, plus an evaluation and a
    built-in robot's lap."""
    invoke("run", "single-vs-multi-track", "--workers", "1")
    engine = db.open_engine()
    db.record_evaluation(
        engine, 1, EvaluationRecord("ckpt-final.pt", "g-track-2", 1, 2500.0, [95.0], 0, 0.0)
    )
    db.record_baseline(
        engine, driver="inferno", track="g-track-1", car="car1-trb1", laps=1, lap_times_s=[60.0]
    )
    return workdir


@pytest.mark.parametrize("cmd", [*COMMANDS, "db upgrade"])
def test_help_everywhere(cmd: str) -> None:
    res = invoke(*cmd.split(), "--help")
    assert "Usage" in res.output and len(res.output) > 200


def test_run_trains_and_rerun_skips(workdir: Path) -> None:
    res = invoke("run", "quickstart")
    assert "queued 1 run(s) of quickstart: run1" in res.output and "run1: done" in res.output
    info = db.get_run(db.open_engine(), "run1")
    assert info.status == "done" and info.steps_done == 2000
    assert (workdir / "results" / "runs" / "run1").is_dir()
    res = invoke("run", "quickstart")
    assert "skipped 1 run(s) already done" in res.output and "nothing to do" in res.output


def test_run_with_steps_seeds_variant_and_two_workers(workdir: Path) -> None:
    res = invoke(
        "run",
        "single-vs-multi-track",
        "--variant",
        "five-tracks",
        "--seeds",
        "3,4",
        "--steps",
        "1000",
        "--workers",
        "2",
    )
    assert "with 2 worker(s)" in res.output
    runs = db.list_runs(db.open_engine())
    assert [(r.variant, r.seed, r.status, r.steps) for r in runs] == [
        ("five-tracks", 3, "done", 1000),
        ("five-tracks", 4, "done", 1000),
    ]
    assert all("4000 -> 1000" in (r.note or "") for r in runs)


def test_queue_then_worker_then_runs_filters(workdir: Path) -> None:
    res = invoke("queue", "single-vs-multi-track", "--seeds", "0")
    assert "queued 2 run(s)" in res.output
    res = invoke("runs", "--status", "queued")
    assert "run1" in res.output and "run2" in res.output
    invoke("cancel", "run2")
    res = invoke("worker")
    assert "run1: done" in res.output and "run2" not in res.output
    res = invoke("runs", "--status", "cancelled")
    assert "run2" in res.output and "run1" not in res.output
    res = invoke("runs", "--experiment", "nope")
    assert "no runs matching" in res.output
    res = invoke("worker")
    assert "the queue is empty" in res.output
    invoke("runs", "--status", "bogus", code=2)


def test_show(filled: Path) -> None:
    res = invoke("show", "run1")
    out = res.output
    assert "single-vs-multi-track / one-track / seed 0" in out and "status done" in out
    assert "episodes 8" in out and '"tracks"' in out and "returns" in out
    assert any(ch in out for ch in "▁▂▃▄▅▆▇█")
    assert "best lap g-track-1" in out and "x inferno" in out
    res = invoke("show", "run99", code=2)
    assert "no run run99" in res.output


def test_compare(filled: Path) -> None:
    res = invoke("compare", "run1", "run3", "--threshold", "100", "--out", str(filled / "cmp"))
    out = res.output
    assert "run1" in out and "run3" in out and "robot" in out
    assert (filled / "cmp.png").stat().st_size > 1000
    assert (filled / "cmp.pdf").exists()
    invoke("compare", "run1", "runX", code=2)


def test_report_figure_warns_about_missing_runs(filled: Path) -> None:
    res = invoke("report", "--figure", "3")
    assert "figure3:" in res.output
    assert (filled / "results" / "figures" / "figure3.png").stat().st_size > 1000
    assert (filled / "results" / "figures" / "figure3.pdf").exists()
    assert "g-track-2" in res.output  # the evaluation table
    db.open_engine()
    # Figure 7 has no runs at all: says so and fails; --all draws what it can.
    res = invoke("report", "--figure", "7", code=1)
    assert "missing" in res.output and "removed seed 0" in res.output
    res = invoke("report", "--all", code=0)
    assert "figure3:" in res.output and "figure4" in res.output
    invoke("report", "--figure", "9", code=2)
    invoke("report", code=2)


def test_report_experiment(workdir: Path) -> None:
    invoke("run", "quickstart")
    res = invoke("report", "--experiment", "quickstart", "--x", "episodes")
    assert "quickstart:" in res.output
    assert (workdir / "results" / "figures" / "quickstart.png").exists()


def test_export(filled: Path) -> None:
    invoke("export", "run2", "--format", "csv")
    df = pd.read_csv(filled / "results" / "exports" / "run2.csv")
    assert len(df) == 8 and {"episode_return", "w_center", "variant"} <= set(df.columns)
    out = filled / "x.parquet"
    invoke("export", "run2", "--format", "parquet", "--out", str(out))
    pq = pd.read_parquet(out)
    assert pq["episode_return"].tolist() == df["episode_return"].tolist()
    invoke("export", "run2", "--format", "xlsx", code=2)


def test_cancel_and_db_upgrade(workdir: Path) -> None:
    invoke("queue", "quickstart")
    assert "run1: cancelled" in invoke("cancel", "run1").output
    assert "already cancelled" in invoke("cancel", "run1").output
    invoke("cancel", "nonsense", code=2)
    res = invoke("db", "upgrade", "--db", f"sqlite:///{workdir / 'other.db'}")
    assert "empty -> 0002" in res.output
    res = invoke("db", "upgrade", "--db", f"sqlite:///{workdir / 'other.db'}")
    assert "already current" in res.output


def test_bad_experiments_file_is_a_clear_error(workdir: Path) -> None:
    bad = workdir / "bad.toml"
    bad.write_text('[experiments.x]\ntracks = ["g-track-1"]\nagent.gama = 0.9\n')
    res = invoke("run", "x", "--experiments", str(bad), code=2)
    assert f"{bad}:3" in res.output and "agent.gama" in res.output and "gamma" in res.output
    res = invoke("run", "nope", code=2)
    assert "no experiment 'nope'" in res.output
    res = invoke("run", "quickstart", "--seeds", "a,b", code=2)
    assert "--seeds" in res.output
    res = invoke("run", "quickstart", "--variant", "zz", code=2)
    assert "no variant 'zz'" in res.output
