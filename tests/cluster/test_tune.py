"""``torcs-lab tune``: a short Ray Tune study with early stopping (ASHA) on a local Ray
(loopback), every trial a run in the real PostgreSQL database, stopped with Ctrl-C and
resumed, read back with `runs`. The stand-in trainer's returns grow faster the lower
the centre penalty, so the study has something to find."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from cluster_helpers import STANDIN, assert_nothing_left, wait_for
from sqlalchemy import select

from torcs_lab import db
from torcs_lab.db.models import Experiment, Run

pytestmark = [pytest.mark.cluster, pytest.mark.postgres]

EPISODES = 24
TOML = f"""
[defaults]
steps = {EPISODES * 500}
seeds = [0]
tracks = ["g-track-1"]
checkpoint_every = 2
episode = {{ kind = "constant", max_steps = 500 }}

[experiments.mini]
description = "a study of the stand-in"

[experiments.mini.tune]
trials = 1
metric = "smoothed_return"
search_seed = 3
concurrent = 2
scheduler = {{ kind = "asha", grace_steps = 2000, reduction_factor = 2 }}
resources = {{ cpu = 1 }}

[experiments.mini.tune.space]
"reward.center" = {{ grid = [0.0, 0.35, 0.7, 1.0] }}
"agent.actor_lr" = {{ loguniform = [1e-5, 1e-3] }}
"""


def _trials(engine: object, study: str) -> list:
    with engine.connect() as conn:  # type: ignore[attr-defined]
        return conn.execute(
            select(Run.id, Run.status, Run.steps_done, Run.error, Run.config, Run.nodes,
                   Run.smoothed_return)
            .join(Experiment, Run.experiment_id == Experiment.id)
            .where(Experiment.name == f"mini.tune-{study}").order_by(Run.id)).all()


def _contiguous(engine: object, run_id: int) -> bool:
    idx = db.episodes_frame(engine, [run_id])["index"].tolist()
    return idx == list(range(len(idx)))


def test_a_study_stops_poor_trials_early_and_records_every_trial(cli, pg_url: str,
                                                                 tmp_path: Path) -> None:
    (tmp_path / "experiments.toml").write_text(TOML)
    res = cli.run("tune", "mini", "--db", pg_url, TORCS_LAB_TRAINER=STANDIN,
                  STANDIN_EPISODE_S="0.1")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "started a local Ray on 127.0.0.1" in res.stdout
    engine = db.open_engine(pg_url)
    trials = _trials(engine, "default")
    assert len(trials) == 4
    assert {t.config["reward"]["center"] for t in trials} == {0.0, 0.35, 0.7, 1.0}
    early = [t for t in trials if t.status == "cancelled"]
    done = [t for t in trials if t.status == "done"]
    assert early and done and len(early) + len(done) == 4
    assert all("stopped early by the ASHA scheduler" in t.error for t in early)
    assert all(t.steps_done < EPISODES * 500 for t in early)
    assert all(t.steps_done == EPISODES * 500 for t in done)
    assert all(t.nodes[-1]["executor"] == "ray-tune" for t in trials)
    assert all(_contiguous(engine, t.id) for t in trials)
    best = max(done, key=lambda t: t.smoothed_return)
    best_line = next(line for line in res.stdout.splitlines() if line.startswith("best:"))
    assert best_line.startswith(f"best: run{best.id} ")
    assert (tmp_path / "results" / "figures" / "mini.tune-default.png").stat().st_size > 0
    # the trials are runs like any other
    runs = cli.run("runs", "--experiment", "mini.tune-default", "--db", pg_url)
    assert runs.returncode == 0 and all(f"run{t.id}" in runs.stdout for t in trials)
    # a finished study run again: restored, nothing trained again
    again = cli.run("tune", "mini", "--db", pg_url, TORCS_LAB_TRAINER=STANDIN)
    assert again.returncode == 0, again.stderr
    assert "resuming study mini.tune-default" in again.stderr + again.stdout
    assert [(t.id, t.steps_done) for t in _trials(engine, "default")] == [
        (t.id, t.steps_done) for t in trials]
    engine.dispose()
    assert_nothing_left()


def test_a_stopped_study_resumes(cli, pg_url: str, tmp_path: Path) -> None:
    (tmp_path / "experiments.toml").write_text(TOML.replace(
        'scheduler = { kind = "asha", grace_steps = 2000, reduction_factor = 2 }',
        'scheduler = "fifo"'))
    engine = db.open_engine(pg_url)
    p = cli.start("tune", "mini", "--study", "ctrlc", "--db", pg_url,
                  TORCS_LAB_TRAINER=STANDIN, STANDIN_EPISODE_S="0.2")
    try:
        wait_for(lambda: any(db.episode_count(engine, t.id) >= 4
                             for t in _trials(engine, "ctrlc")),
                 timeout=120, what="a trial with four episodes")
        p.send_signal(signal.SIGINT)
        out, errtext = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, errtext
    assert "`torcs-lab tune mini --study ctrlc` resumes it" in out
    stopped = [t for t in _trials(engine, "ctrlc") if t.status == "cancelled"]
    assert stopped and all(t.error is None or "stopped early" not in t.error for t in stopped)
    kept = {t.id: db.episodes_frame(engine, [t.id]).set_index("index")["created"]
            for t in stopped}

    res = cli.run("tune", "mini", "--study", "ctrlc", "--db", pg_url,
                  TORCS_LAB_TRAINER=STANDIN)
    assert res.returncode == 0, res.stdout + res.stderr
    trials = _trials(engine, "ctrlc")
    assert len(trials) == 4 and all(t.status == "done" for t in trials)
    for t in trials:
        assert t.steps_done == EPISODES * 500 and _contiguous(engine, t.id)
        assert db.episode_count(engine, t.id) == EPISODES
    for rid, before in kept.items():  # resumed from their checkpoints, not from scratch
        after = db.episodes_frame(engine, [rid]).set_index("index")["created"]
        first = before.index[before.index < 2]
        assert (after.loc[first] == before.loc[first]).all()
        assert len(_trials_nodes(engine, rid)) == 2
    engine.dispose()
    assert_nothing_left()


def _trials_nodes(engine: object, run_id: int) -> list:
    with engine.connect() as conn:  # type: ignore[attr-defined]
        return conn.scalar(select(Run.nodes).where(Run.id == run_id)) or []
