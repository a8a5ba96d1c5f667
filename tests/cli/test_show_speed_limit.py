"""`torcs-lab show` says how a speed-limited run's limit changed, and the limit each
periodic evaluation drove under, on a copy of the committed beyond database."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

from typer.testing import CliRunner

from torcs_lab.cli import app

BEYOND = Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db"


def _show(url: str, run: str) -> str:
    res = CliRunner().invoke(app, ["show", run, "--db", url])
    assert res.exit_code == 0, res.output
    return " ".join(res.output.split())


def test_show_prints_the_speed_limit_a_run_drove_under(tmp_path: Path) -> None:
    path = tmp_path / "beyond.db"
    shutil.copy(BEYOND, path)
    url = f"sqlite:///{path}"
    # run161 (the rising limit) was recorded before episodes kept their limit: from its
    # schedule, at the first episode starting at or after each mark
    out = _show(url, "run161")
    assert ("speed limit (stepwise): 80 km/h from step 0, 100 km/h from step 61,474, 120 km/h "
            "from step 91,552") in out
    assert "200 km/h from step 210,162 best lap" in out
    # an evaluation drives under the last training episode's limit before its step
    assert "step 61,474: held-out 4/4 lapped, 3,649 m; training 4/5 lapped, 3,766 m; under " \
        "80 km/h" in out
    assert "step 300,000: held-out 1/4 lapped, 1,354 m; training 1/5 lapped, 2,524 m; under " \
        "200 km/h" in out
    # as an earned limit records them (one per episode), here up and down every 10 episodes
    earned = {"kind": "earned", "start": 80.0, "max": 200.0}
    with sqlite3.connect(path) as c:
        c.execute("UPDATE runs SET config = json_set(config, '$.speed_limit_kmh', json(?)) "
                  "WHERE id = 161", (json.dumps(earned),))
        c.execute("UPDATE episodes SET speed_limit_kmh = 80 + 10 * ((episode_index / 10) % 2)"
                  " WHERE run_id = 161")
        steps = dict(c.execute("SELECT episode_index, global_step FROM episodes "
                               "WHERE run_id = 161").fetchall())
    out = _show(url, "run161")
    assert "speed limit (earned): 80 km/h from step 0, 90 km/h from step " \
        f"{steps[10]:,}, 80 km/h from step {steps[20]:,}" in out
    assert f"... ({56 - 12} more changes)" in out  # 553 episodes: 56 blocks of 10
    assert f"90 km/h from step {steps[550]:,} best lap" in out
    plain = _show(url, "run115")  # the recipe: no limit
    assert "speed limit" not in plain and "under" not in plain
