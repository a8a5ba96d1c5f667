"""What `--executor ray`, `--storage` and `tune` refuse before anything is queued or any
Ray is started (no Ray cluster here: `make test-cluster` has those), and the
experiments file's tune table."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from cli_helpers import invoke

from torcs_lab.experiments.loader import ConfigError, load_experiments
from torcs_lab.experiments.study import study_experiment, trial_config

TUNE = """
[experiments.quickstart.tune]
trials = 2
[experiments.quickstart.tune.space]
"agent.actor_lr" = { loguniform = [1e-5, 1e-3] }
reward.center = { uniform = [0.0, 1.0] }
"""


def test_ray_missing_is_one_line(workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    res = invoke("run", "quickstart", "--executor", "ray", code=2)
    assert res.stderr.strip().splitlines() == [
        "error: --executor ray needs Ray, which is not installed: pip install -e '.[ray]' "
        "(make setup installs it)"]
    assert not (workdir / "results" / "torcs-lab.db").exists()


def test_bad_ray_and_storage_options_are_refused_before_anything_is_queued(
        workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # nothing below may get as far as Ray
    res = invoke("run", "quickstart", "--executor", "ray", "--run-cpus", "0", code=2)
    assert "--run-cpus 0 --run-gpus 0: a run needs a CPU or a GPU" in res.stderr
    res = invoke("run", "nope", "--executor", "ray", code=2)
    assert "no experiment 'nope'" in res.stderr
    res = invoke("run", "quickstart", "--executor", "ray", "--storage", "nosuch://b/x", code=2)
    assert "--storage nosuch://b/x: not a storage URI pyarrow.fs can open" in res.stderr
    (workdir / "a-file").write_text("")
    res = invoke("run", "quickstart", "--storage", str(workdir / "a-file" / "x"), code=2)
    assert "cannot make the folder" in res.stderr
    res = invoke("run", "quickstart", "--executor", "dask", code=2)
    assert "'dask' is not one of 'local', 'ray'" in res.stderr
    res = invoke("tune", "quickstart", code=2)
    assert "has no tune table: add [experiments.quickstart.tune]" in res.stderr
    assert not (workdir / "results" / "torcs-lab.db").exists()


def test_storage_folder_on_the_local_executor(workdir: Path) -> None:
    invoke("run", "quickstart", "--storage", str(workdir / "ckpt"))
    from torcs_lab import db

    info = db.get_run(db.open_engine(), 1)
    assert info.status == "done" and info.checkpoint_dir.parent == workdir / "ckpt"


def test_the_tune_table_is_checked_with_lines(tmp_path: Path) -> None:
    base = (Path(__file__).parent / "conftest.py").read_text().split('CLI_TOML = """')[1]
    toml = base.split('"""')[0]
    good = tmp_path / "good.toml"
    good.write_text(toml + TUNE)
    spec = load_experiments(good).get("quickstart").study
    assert spec is not None and spec.trials == 2 and spec.metric == "smoothed_return"
    assert [d.key for d in spec.space] == ["agent.actor_lr", "reward.center"]
    cfg = load_experiments(good).get("quickstart").variants["default"].configs[0]
    t = trial_config(cfg, {"agent.actor_lr": 3e-4, "episode.max_steps": 612.7}, steps=1000)
    assert t.agent.actor_lr == 3e-4 and t.episode.max_steps == 613 and t.steps == 1000
    assert study_experiment("quickstart", "lr") == "quickstart.tune-lr"

    bad = tmp_path / "bad.toml"
    bad.write_text(toml + TUNE.replace("trials = 2", 'trials = 0\nmetric = "eval_distance"\n'
                                       "scheduler = { kind = \"hyperband\" }")
                   + '"episode.increment" = { randint = [5, 20] }\n'
                   + '"agent.gama" = { choice = [0.9] }\n')
    with pytest.raises(ConfigError) as e:
        load_experiments(bad)
    text = str(e.value)
    assert "trials must be an integer >= 1" in text
    assert "metric eval_distance needs periodic evaluation" in text
    assert "scheduler must be" in text
    assert "episode.increment has no effect: the episode of variant 'default' is constant" in text
    assert "agent.gama is not a run-config key" in text
    assert f"{bad}:" in text and "experiment 'quickstart'" in text
