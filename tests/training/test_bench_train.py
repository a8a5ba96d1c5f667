"""`torcs-lab bench train --json` runs end to end on real TORCS (a smoke run, not a timing)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from torcs_lab.cli import app
from torcs_lab.training.cores import update_thread_wanted

pytestmark = pytest.mark.torcs


def test_bench_train_json(torcs_robot: None) -> None:
    # a 100-transition replay fills within the 540 steps: the memory samples show it
    res = CliRunner().invoke(app, ["bench", "train", "--steps", "500", "--warmup", "40",
                                   "--runs", "2", "--repeats", "1", "--buffer-size", "100",
                                   "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert out["settings"]["runs"] == 2 and out["settings"]["batch_size"] == 32
    assert out["steps_per_s"] > 0 and out["parallel_steps_per_s"] > 0
    assert out["learner_only_steps_per_s"] > 0
    assert out["parallel_ratio"] == pytest.approx(
        out["parallel_steps_per_s"] / out["steps_per_s"])
    assert len(out["single_samples"]) == 1 and len(out["parallel_samples"]) == 1
    # both ways of updating were measured; steps_per_s is the default's: the update thread
    # for a lone run with two cores, the loop's thread for runs that share them
    single, parallel = update_thread_wanted(1), update_thread_wanted(2)
    assert out["update_thread"] == {"single": single, "parallel": parallel}
    assert out["steps_per_s"] == (out["update_thread_steps_per_s"] if single
                                  else out["inline_update_steps_per_s"])
    assert out["update_thread_steps_per_s"] > 0
    assert out["update_thread_ratio"] == pytest.approx(
        out["update_thread_steps_per_s"] / out["inline_update_steps_per_s"])
    il = out["interleaved"]
    assert il["block_steps"] == 50 and min(il["blocks"].values()) >= 1
    assert set(il["ms_per_step"]) == {"inline", "thread", "learner"}
    assert il["thread_vs_learner"] == pytest.approx(
        il["ms_per_step"]["learner"] / il["ms_per_step"]["thread"])
    assert set(out["machine"]) == {"cpu", "cores", "python", "torch", "load_avg_1m"}
    mem = out["memory"]
    assert (mem["replay_capacity"], mem["replay_filled"]) == (100, 100)
    assert out["settings"]["buffer_size"] == 100
    steps = [step for step, _mb in mem["rss_mb_by_step"]]
    assert steps == sorted(steps) and steps[0] == 0 and steps[-1] >= 500
    assert all(mb > 0 for _step, mb in mem["rss_mb_by_step"])
    assert mem["peak_rss_mb"] >= max(mb for _step, mb in mem["rss_mb_by_step"])


def test_bench_inputs_json(torcs_robot: None) -> None:
    res = CliRunner().invoke(app, ["bench", "inputs", "--steps", "100", "--warmup", "40",
                                   "--repeats", "1", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    rows = {r["mask"]: r for r in out["masks"]}
    assert [(m, rows[m]["inputs"]) for m in ("all", "even", "odd")] == \
        [("all", 29), ("even", 16), ("odd", 15)]
    assert rows["all"]["ratio_vs_base"] == 1.0 and rows["all"]["learner_ratio_vs_base"] == 1.0
    for r in rows.values():
        assert r["steps_per_s"] > 0 and r["learner_steps_per_s"] > 0
        assert r["ratio_vs_base"] == pytest.approx(r["steps_per_s"] / rows["all"]["steps_per_s"])
