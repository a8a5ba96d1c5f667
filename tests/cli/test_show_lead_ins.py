"""`torcs-lab show` says how many simulator steps a random-start run's lead-ins drove
(outside its step budget), on a copy of the committed beyond database."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

from typer.testing import CliRunner

from torcs_lab.cli import app

BEYOND = Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db"


def test_show_counts_the_lead_ins_of_a_random_start_run(tmp_path: Path) -> None:
    path = tmp_path / "beyond.db"
    shutil.copy(BEYOND, path)
    url = f"sqlite:///{path}"
    # run112 (random_start 0.5) was trained before the count was kept
    res = CliRunner().invoke(app, ["show", "run112", "--db", url])
    assert res.exit_code == 0, res.output
    assert ("lead-ins (random_start 0.5): not counted (497 episodes recorded before "
            "torcs-lab kept the count)") in " ".join(res.output.split())
    with sqlite3.connect(path) as c:  # as a trainer of this revision records them
        c.execute("UPDATE episodes SET lead_in_steps = CASE WHEN episode_index < 10 "
                  "THEN 100 + episode_index ELSE 0 END WHERE run_id = 112")
    res = CliRunner().invoke(app, ["show", "run112", "--db", url])
    assert res.exit_code == 0, res.output
    assert ("lead-ins (random_start 0.5): 1,045 simulator steps in 10 episodes, outside the "
            "step budget") in " ".join(res.output.split())
    plain = CliRunner().invoke(app, ["show", "run115", "--db", url])  # the recipe: none
    assert plain.exit_code == 0 and "lead-ins" not in plain.output
