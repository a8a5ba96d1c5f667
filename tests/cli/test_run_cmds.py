"""``run``, ``queue``, ``worker`` and ``cancel`` through Typer's CliRunner, on a real SQLite
file, with the stand-in trainer (no TORCS)."""

from __future__ import annotations

from pathlib import Path

from cli_helpers import invoke, table

from torcs_lab import db


def _runs() -> list[tuple[str, str, int, str, int, int]]:
    return [(r.name, r.variant, r.seed, r.status, r.steps, r.steps_done)
            for r in db.list_runs(db.open_engine())]


def test_run_trains_and_rerun_skips(workdir: Path) -> None:
    res = invoke("run", "quickstart")
    assert res.stdout.splitlines()[0] == "queued 1 run(s) of quickstart: run1"
    assert res.stdout.splitlines()[-1] == "run1: done"
    assert _runs() == [("run1", "default", 0, "done", 2000, 2000)]
    checkpoints = db.get_run(db.open_engine(), "run1").checkpoint_dir
    assert checkpoints is not None and (checkpoints / "standin-checkpoint.json").is_file()
    res = invoke("run", "quickstart")
    assert res.stdout.splitlines() == [
        "skipped 1 run(s) already done with the same config: run1",
        "nothing to do: every run is done",
    ]


def test_run_with_steps_seeds_variant_and_two_workers(workdir: Path) -> None:
    res = invoke("run", "single-vs-multi-track", "--variant", "five-tracks", "--seeds", "3,4",
                 "--steps", "1000", "--workers", "2", "--device", "cpu")
    assert "training 2 run(s) with 2 worker(s); results in sqlite:///" in res.stdout
    assert _runs() == [("run1", "five-tracks", 3, "done", 1000, 1000),
                       ("run2", "five-tracks", 4, "done", 1000, 1000)]
    notes = [r.note or "" for r in db.list_runs(db.open_engine())]
    assert all(n.startswith("steps 4000 -> 1000 (--steps)") for n in notes), notes


def test_run_exit_code_says_a_run_failed(workdir: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("STANDIN_FAIL_RUN", "1")
    res = invoke("run", "quickstart", code=1)
    assert res.stdout.splitlines()[-1] == "run1: failed"
    assert _runs()[0][3] == "failed"


def test_queue_then_worker_then_runs_filters(workdir: Path) -> None:
    res = invoke("queue", "single-vs-multi-track", "--seeds", "0")
    assert res.stdout == "queued 2 run(s) of single-vs-multi-track: run1, run2\n"
    res = invoke("queue", "single-vs-multi-track", "--seeds", "0")
    assert res.stdout == "2 run(s) already queued or running: run1, run2\n"
    queued = table(invoke("runs", "--status", "queued").stdout, "runs")
    assert queued.column("run") == ["run1", "run2"]
    assert queued.column("variant") == ["one-track", "five-tracks"]
    assert invoke("cancel", "run2").stdout == "run2: cancelled\n"
    res = invoke("worker", "--max-runs", "5")
    assert res.stdout == "run1: done\n"
    cancelled = table(invoke("runs", "--status", "cancelled").stdout, "runs")
    assert cancelled.column("run") == ["run2"]
    assert invoke("runs", "--experiment", "nope").stdout.splitlines()[-1] == (
        "no runs matching the filters")
    assert invoke("worker").stdout == "the queue is empty\n"


def test_worker_only_claims_its_experiment(workdir: Path) -> None:
    invoke("queue", "quickstart")
    invoke("queue", "reward-center-penalty", "--variant", "removed")
    res = invoke("worker", "--experiment", "reward-center-penalty")
    assert res.stdout == "run2: done\n"
    assert [r[3] for r in _runs()] == ["queued", "done"]


def test_cancel(workdir: Path) -> None:
    invoke("queue", "quickstart")
    assert invoke("cancel", "run1").stdout == "run1: cancelled\n"
    assert invoke("cancel", "1").stdout == "run1: already cancelled\n"
    res = invoke("cancel", "nonsense", code=2)
    assert "bad run name 'nonsense'" in res.stderr
    res = invoke("cancel", "run7", code=2)
    assert "no run run7" in res.stderr


def test_bad_input_is_a_clear_error(workdir: Path) -> None:
    bad = workdir / "bad.toml"
    bad.write_text('[experiments.x]\ntracks = ["g-track-1"]\nagent.gama = 0.9\n')
    res = invoke("run", "x", "--experiments", str(bad), code=2)
    assert f"{bad}:3" in res.stderr and "agent.gama" in res.stderr and "gamma" in res.stderr
    res = invoke("run", "nope", code=2)
    assert "no experiment 'nope'" in res.stderr
    res = invoke("run", "quickstart", "--seeds", "a,b", code=2)
    assert "--seeds 'a,b': expected integers separated by commas" in res.stderr
    res = invoke("queue", "quickstart", "--seeds", ",", code=2)
    assert "--seeds ',': give a comma-separated list" in res.stderr
    res = invoke("run", "quickstart", "--variant", "zz", code=2)
    assert "no variant 'zz'" in res.stderr
    res = invoke("run", "quickstart", "--device", "tpu", code=2)
    assert "'tpu' is not one of 'cpu', 'cuda', 'auto'" in res.stderr
    res = invoke("run", "quickstart", "--steps", "0", code=2)
    assert "Invalid value for '--steps'" in res.stderr
    res = invoke("run", "quickstart", "--workers", "0", code=2)
    assert "Invalid value for '--workers'" in res.stderr
    assert db.list_runs(db.open_engine()) == []  # nothing was queued by the bad calls
