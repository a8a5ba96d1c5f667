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
