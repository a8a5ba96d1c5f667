"""``torcs-lab bench update`` / ``bench learn`` through the real CLI (typer CliRunner)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from torcs_lab.cli import app

runner = CliRunner()
MACHINE_KEYS = {"cpu", "cores", "python", "torch", "load_avg_1m"}  # every bench's "machine"


def test_bench_update_json_has_all_rates() -> None:
    res = runner.invoke(app, ["bench", "update", "--repeats", "1", "--updates", "3",
                              "--threads", "1", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for key in ("updates_per_s", "eager_updates_per_s", "sb3_updates_per_s"):
        assert out[key] > 0, key
    assert out["settings"]["batch"] == 32 and out["settings"]["threads"] == 1
    assert out["ratio_vs_sb3"] == pytest.approx(out["updates_per_s"] / out["sb3_updates_per_s"])
    assert set(out["machine"]) == MACHINE_KEYS and out["machine"]["cores"] >= 1
    assert out["settings"]["eager_update_impl"] == "autograd"  # the documented reference update
    assert len(out["load_avg_1m_during"]) == 1
    # the floor: the update's products, one fused Adam step, one soft target update
    parts = [out[k] for k in ("gemm_floor_ms", "adam_floor_ms", "target_floor_ms")]
    assert all(p > 0 for p in parts)
    assert out["floor_ms"] == pytest.approx(sum(parts))
    assert out["overhead_vs_floor"] == pytest.approx(out["ms_per_update"] / out["floor_ms"])
    # each repeat's own ratios (one repeat here: the same as the medians')
    pair = out["paired"]
    assert pair["overhead_vs_floor_each"] == [pytest.approx(out["overhead_vs_floor"])]
    assert pair["overhead_vs_floor"] == pytest.approx(out["overhead_vs_floor"])
    assert pair["ratio_vs_sb3"] == pytest.approx(out["ratio_vs_sb3"])
    assert out["floor"]["products"] == 45 and out["floor"]["mflop"] == pytest.approx(93.3312)
    assert out["settings"]["update_backend"] in ("native", "python")


def test_bench_update_text_and_bad_impl() -> None:
    res = runner.invoke(app, ["bench", "update", "--repeats", "1", "--updates", "2",
                              "--no-sb3", "--batch", "8"])
    assert res.exit_code == 0, res.output
    assert "machine:" in res.stdout and "ours/eager" in res.stdout
    assert "ours / floor" in res.stdout
    assert "per repeat  ours / floor median" in res.stdout and "ours/SB3 median" not in res.stdout
    bad = runner.invoke(app, ["bench", "update", "--impl", "jax"])
    assert bad.exit_code == 2
    assert "'jax' is not one of 'fused', 'native', 'python', 'autograd'" in bad.output


def test_bench_learn_reports_failure_for_a_too_short_run() -> None:
    res = runner.invoke(app, ["bench", "learn", "--seeds", "1", "--steps", "300", "--json"])
    assert res.exit_code == 1  # 300 steps cannot swing the pendulum up
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["passed"] is False and len(out["seeds"][0]["eval_returns"]) == 10
    assert np.mean(out["seeds"][0]["eval_returns"]) < -250
    assert set(out["machine"]) == MACHINE_KEYS
