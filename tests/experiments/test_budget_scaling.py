"""The `--steps` rule for schedules: the episode axis is compressed by steps/budget, which
keeps each schedule's start and its end point at the end of the budget."""

from __future__ import annotations

from pathlib import Path

import pytest

from torcs_lab.common.config import LinearSchedule, RunConfig, StepwiseSchedule
from torcs_lab.experiments.loader import load_experiments

REPO = Path(__file__).parents[2]


def _episode_limits_until(cfg: RunConfig) -> list[int]:
    """Episode limits of a run whose every episode runs to its limit, until the budget."""
    limits, used, k = [], 0, 0
    while used < cfg.steps:
        limits.append(cfg.episode.limit(k))
        used += limits[-1]
        k += 1
    return limits


def test_growing_episode_keeps_start_and_end() -> None:
    paper = RunConfig(episode={"kind": "growing", "start": 1500, "increment": 10})
    small = paper.scaled_to(150_000)
    assert small.schedule_scale == pytest.approx(0.03)
    full, short = _episode_limits_until(paper), _episode_limits_until(small)
    assert short[0] == full[0] == 1500
    assert short[-1] == pytest.approx(full[-1], rel=0.05)  # ~10,100 steps at both budgets
    assert len(short) == pytest.approx(len(full) * 0.03, rel=0.1)


def test_reward_schedules_scale_their_episodes() -> None:
    cfg = RunConfig(reward={
        "center": {"kind": "linear", "start": 1.0, "end": 0.0, "episodes": 1000},
        "speed": {"kind": "stepwise", "steps": [[0, 1.0], [10, 2.0], [20, 3.0], [500, 4.0]]}})
    small = cfg.scaled_to(150_000)
    assert small.reward.center == LinearSchedule(kind="linear", start=1.0, end=0.0, episodes=30)
    assert small.reward.speed == StepwiseSchedule(
        kind="stepwise", steps=[(0, 1.0), (1, 2.0), (2, 3.0), (15, 4.0)])
    assert small.reward.lateral == 1.0 and small.agent.noise == cfg.agent.noise
    assert cfg.scaled_to(cfg.steps) is cfg


def test_a_speed_limit_schedule_scales_like_the_reward_schedules() -> None:
    cfg = RunConfig(steps=300_000, speed_limit_kmh={
        "kind": "stepwise", "per": "step", "steps": [[0, 80.0], [60_000, 100.0], [210_000, 200.0]]})
    small = cfg.scaled_to(30_000)
    assert small.speed_limit_kmh == StepwiseSchedule(
        kind="stepwise", per="step", steps=[(0, 80.0), (6_000, 100.0), (21_000, 200.0)])
    linear = RunConfig(speed_limit_kmh={"kind": "linear", "start": 60.0, "end": 160.0,
                                        "episodes": 1000}).scaled_to(150_000)
    assert linear.speed_limit_kmh == LinearSchedule(kind="linear", start=60.0, end=160.0,
                                                    episodes=30)
    for limit in (None, 120.0):  # a number or no limit: as it is
        assert RunConfig(speed_limit_kmh=limit).scaled_to(150_000).speed_limit_kmh == limit


def test_steps_override_scales_and_notes_it() -> None:
    exps = load_experiments(REPO / "experiments.toml", check_tracks=False)
    (run,) = exps.get("growing-episode").runs(variants=["growing"], seeds=[0], steps=150_000)
    assert run.config.steps == 150_000 and run.config.episode.increment == 333
    assert run.config.schedule_scale == pytest.approx(0.03)
    assert run.note == "steps 5000000 -> 150000 (--steps); episode schedules x0.03"
    (plain,) = exps.get("growing-episode").runs(variants=["growing"], seeds=[0])
    assert plain.config.schedule_scale == 1.0 and plain.note is None
