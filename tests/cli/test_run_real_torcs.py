"""`torcs-lab run quickstart` end to end: the real DDPGTrainer on the real TORCS, real SQLite,
then `show` and `report` on what it recorded (the chain `make demo` runs, scaled down)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from torcs_lab import db
from torcs_lab.cli import app
from torcs_lab.experiments.runner import provenance
from torcs_lab.paths import REPO_ROOT

pytestmark = pytest.mark.torcs


def _torcs_missing() -> str | None:
    try:
        from torcs_lab.torcs import install

        install.find_torcs()
        if install.overlay_ready() is None and not install.robot_so().is_file():
            return "the torcslab robot is not built; run `make setup`"
    except Exception as e:  # not installed, or the bridge is missing
        return str(e)
    return None


@pytest.mark.skipif(_torcs_missing() is not None, reason=f"real TORCS: {_torcs_missing()}")
def test_quickstart_runs_on_real_torcs(workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TORCS_LAB_TRAINER")
    runner = CliRunner()
    shipped = str(REPO_ROOT / "experiments.toml")
    res = runner.invoke(app, ["run", "quickstart", "--experiments", shipped, "--steps", "600"])
    assert res.exit_code == 0, (res.output, res.exception)
    info = db.get_run(db.open_engine(), "run1")
    assert info.status == "done", info.error
    # the commit the tree is at; None in a copy without .git (provenance says so itself)
    assert info.steps_done == 600 and info.git_commit == provenance()["git_commit"]
    eps = db.episodes_frame(db.open_engine(), [1])
    assert len(eps) >= 1 and eps["length"].sum() == 600
    assert set(eps["track"]) == {"g-track-1"}
    assert any(info.checkpoint_dir.iterdir())
    res = runner.invoke(app, ["report", "--experiment", "quickstart", "--experiments", shipped])
    assert res.exit_code == 0, res.output
    assert (workdir / "results" / "figures" / "quickstart.png").stat().st_size > 1000
    # the quickstart config evaluates the final policy (eval_every): show lists it
    res = runner.invoke(app, ["show", "run1"])
    assert res.exit_code == 0, res.output
    assert "evaluations during training" in res.output and "step       600:" in res.output
    evals = db.evaluations_of(db.open_engine(), 1)
    assert {e.track for e in evals} == {"g-track-2", "g-track-1"} and {e.step for e in evals} \
        == {600}
    # the run's driver as a small agent file, then driven without a database
    agent = workdir / "quick.agent.pt"
    res = runner.invoke(app, ["export-agent", "run1", "-o", str(agent), "--checkpoint",
                              "latest"])
    assert res.exit_code == 0, res.output
    assert agent.is_file() and "run1 (quickstart/default, seed 0)" in res.output
    # the source names the step of the checkpoint exported, not the run's last step
    import shutil

    early = info.checkpoint_dir / "early.pt"
    shutil.copy(info.checkpoint_dir / "latest.pt", early)
    state = json.loads((info.checkpoint_dir / "latest.state.json").read_text())
    (info.checkpoint_dir / "early.state.json").write_text(json.dumps({**state,
                                                                      "global_step": 123}))
    res = runner.invoke(app, ["export-agent", "run1", "-o", str(workdir / "early.agent.pt"),
                              "--checkpoint", str(early)])
    assert res.exit_code == 0, res.output
    assert "early.pt, 123 steps" in res.output, res.output
    res = runner.invoke(app, ["drive", "--agent", str(agent), "--track", "e-track-3",
                              "--json", "--no-builtin"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["track"] == "e-track-3" and rep["builtin_ratio"] is None
    assert {"laps", "lap_times_s", "distance_m"} <= rep.keys() and rep["distance_m"] >= 0
    res = runner.invoke(app, ["drive", "--agent", str(workdir / "nope.pt"), "--track",
                              "e-track-3"])
    assert res.exit_code == 2 and "no such file" in res.stderr


@pytest.mark.skipif(_torcs_missing() is not None, reason=f"real TORCS: {_torcs_missing()}")
def test_extend_continues_a_finished_run_on_real_torcs(workdir: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """`extend run1 --steps 1000`: a new run with run1's history and checkpoints, which
    `run --steps 1000` (the same config) trains on from step 500; run1 stays as it was."""
    from torcs_lab.experiments.loader import load_experiments

    monkeypatch.delenv("TORCS_LAB_TRAINER")
    runner = CliRunner()
    shipped = str(REPO_ROOT / "experiments.toml")

    def cli(*args: str, code: int = 0) -> str:
        res = runner.invoke(app, list(args))
        assert res.exit_code == code, (res.output, res.exception)
        return res.output

    cli("run", "quickstart", "--experiments", shipped, "--steps", "500")
    engine = db.open_engine()
    before = db.episodes_frame(engine, [1])
    out = cli("extend", "run1", "--steps", "1000")
    assert "run2: run1 from step 500 to 1,000, queued to resume" in out
    run2 = db.get_run(engine, "run2")
    fresh = load_experiments(Path(shipped)).get("quickstart").runs(steps=1000)[0].config
    assert run2.status == "queued" and run2.config_hash == fresh.config_hash()
    assert run2.note == "extends run1 from step 500" and run2.steps_done == 500
    copied = db.episodes_frame(engine, [2])
    assert copied.drop(columns="run_id").equals(before.drop(columns="run_id"))
    state = json.loads((run2.checkpoint_dir / "latest.state.json").read_text())
    assert state["config_hash"] == fresh.config_hash() and state["global_step"] == 500
    # again: the run is there; too few steps, unknown runs: said, nothing made
    assert "run2: run1 from step 500 to 1,000, already there (queued)" in cli(
        "extend", "run1", "--steps", "1000")
    out = cli("extend", "run1", "run9", "--steps", "400", code=1)
    assert "--steps 400: run1 already has 500 steps; give more" in out
    assert "no run run9 in the database" in out
    assert "run2 is queued: only a finished run can be extended" in cli(
        "extend", "run2", "--steps", "2000", code=1)

    cli("run", "quickstart", "--experiments", shipped, "--steps", "1000")
    assert [r.name for r in db.list_runs(engine)] == ["run1", "run2"]
    run2 = db.get_run(engine, "run2")
    assert run2.status == "done" and run2.steps_done == 1000, run2.error
    after = db.episodes_frame(engine, [2])
    assert after["length"].sum() == 1000 and len(after) > len(before)
    assert after.head(len(before)).drop(columns="run_id").equals(before.drop(columns="run_id"))
    assert {e.step for e in db.evaluations_of(engine, 2)} == {500, 1000}
    run1 = db.get_run(engine, "run1")
    assert run1.status == "done" and run1.steps == 500 and len(db.episodes_frame(engine, [1])) \
        == len(before)
