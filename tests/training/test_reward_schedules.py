"""The reward of Ganesh et al. and the schedules, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torcs_lab.common.config import (
    EpisodeSchedule,
    LinearSchedule,
    Reward,
    StepwiseSchedule,
    scheduled_value,
)
from torcs_lab.training.reward import GaneshReward, RewardWeights, ganesh_reward, weights_at

ONES = RewardWeights()


def _obs(speed_x: float, angle: float, pos: float) -> dict[str, np.ndarray]:
    return {"speedX": np.array([speed_x], np.float32), "angle": np.array([angle], np.float32),
            "trackPos": np.array([pos], np.float32)}


def test_straight_on_the_centre_line_is_the_speed() -> None:
    assert ganesh_reward(100.0, 0.0, 0.0, ONES) == pytest.approx(100.0)


def test_all_three_terms() -> None:
    # 100 km/h at 60 degrees, halfway to the left edge:
    # 100*cos60 - |100*sin60| - 100*0.5 = 50 - 86.6025 - 50
    assert ganesh_reward(100.0, math.pi / 3, 0.5, ONES) == pytest.approx(-86.60254, abs=1e-4)
    # the lateral term is symmetric in the angle, the centre term in the side
    assert ganesh_reward(100.0, -math.pi / 3, -0.5, ONES) == pytest.approx(-86.60254, abs=1e-4)


def test_weights_scale_each_term() -> None:
    w = RewardWeights(speed=2.0, lateral=0.5, center=0.0)
    # 2*80*cos(0.1) - 0.5*80*sin(0.1) = 159.2007 - 3.99334
    assert ganesh_reward(80.0, 0.1, 0.9, w) == pytest.approx(155.20736, abs=1e-4)
    half_center = RewardWeights(center=0.5)
    assert ganesh_reward(50.0, 0.0, -0.4, half_center) == pytest.approx(50.0 - 0.5 * 50 * 0.4)


def test_units_ms_divides_the_speed_by_3_6() -> None:
    # 36 km/h = 10 m/s, 0.2 from the centre: 10 - 0 - 10*0.2
    assert ganesh_reward(36.0, 0.0, 0.2, ONES, units="ms") == pytest.approx(8.0)
    assert ganesh_reward(36.0, 0.0, 0.2, ONES, units="kmh") == pytest.approx(28.8)
    with pytest.raises(ValueError, match="kmh"):
        ganesh_reward(36.0, 0.0, 0.0, ONES, units="mph")


def test_driving_backwards_is_penalised() -> None:
    assert ganesh_reward(-20.0, 0.0, 0.0, ONES) == pytest.approx(-20.0)
    # ... and with an offset both terms penalise: -20 - 20*0.5
    assert ganesh_reward(-20.0, 0.0, 0.5, ONES) == pytest.approx(-30.0)


def test_observation_form_matches_the_formula() -> None:
    w = RewardWeights(speed=1.0, lateral=0.7, center=0.3)
    for vx, th, pos in [(120.0, 0.2, -0.3), (5.0, -1.2, 1.4), (0.0, 0.5, 0.5)]:
        for units in ("kmh", "ms"):
            got = GaneshReward(w, units)(_obs(vx, th, pos))
            want = ganesh_reward(vx, float(np.float32(th)), float(np.float32(pos)), w, units)
            assert got == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_reward_weights_from_schedules() -> None:
    cfg = Reward(center=LinearSchedule(kind="linear", start=1.0, end=0.0, episodes=100),
                 lateral=StepwiseSchedule(kind="stepwise", steps=[(0, 1.0), (10, 0.5)]),
                 speed=2.0)
    assert weights_at(cfg, 0) == RewardWeights(speed=2.0, lateral=1.0, center=1.0)
    assert weights_at(cfg, 9) == RewardWeights(speed=2.0, lateral=1.0, center=0.91)
    w50 = weights_at(cfg, 50)
    assert (w50.lateral, w50.center) == (0.5, pytest.approx(0.5))
    assert weights_at(cfg, 250).center == 0.0  # held at the end value
    assert weights_at(cfg, 250).as_dict() == {"speed": 2.0, "lateral": 0.5, "center": 0.0}


def test_scheduled_value_by_hand() -> None:
    lin = LinearSchedule(kind="linear", start=0.5, end=1.5, episodes=4)
    assert [scheduled_value(lin, k) for k in range(6)] == [0.5, 0.75, 1.0, 1.25, 1.5, 1.5]
    step = StepwiseSchedule(kind="stepwise", steps=[(0, 3.0), (2, 2.0), (5, 1.0)])
    assert [scheduled_value(step, k) for k in range(7)] == [3.0, 3.0, 2.0, 2.0, 2.0, 1.0, 1.0]
    assert scheduled_value(0.25, 1000) == 0.25


def test_a_stepwise_schedule_per_step_reads_the_step_not_the_episode() -> None:
    per_step = StepwiseSchedule(kind="stepwise", steps=[(0, 1.0), (150_000, 0.75)], per="step")
    # an episode takes the value in force at its first step, whatever its index
    assert [scheduled_value(per_step, 5, s) for s in (0, 149_999, 150_000, 290_000)] == [
        1.0, 1.0, 0.75, 0.75]
    assert scheduled_value(per_step, 10_000, 0) == 1.0
    per_episode = StepwiseSchedule(kind="stepwise", steps=[(0, 1.0), (150_000, 0.75)])
    assert scheduled_value(per_episode, 5, 290_000) == 1.0
    cfg = Reward(center=per_step)
    assert weights_at(cfg, 3, 200_000).center == 0.75


def test_per_is_left_out_of_the_hash_at_its_default() -> None:
    from torcs_lab.common.config import RunConfig
    marks = [[0, 1.0], [300, 0.5]]
    before = RunConfig.model_validate(
        {"reward": {"center": {"kind": "stepwise", "steps": marks}}})
    explicit = RunConfig.model_validate(
        {"reward": {"center": {"kind": "stepwise", "steps": marks, "per": "episode"}}})
    per_step = RunConfig.model_validate(
        {"reward": {"center": {"kind": "stepwise", "steps": marks, "per": "step"}}})
    assert "per" not in before.to_json() and before.config_hash() == explicit.config_hash()
    assert per_step.config_hash() != before.config_hash()
    assert '"per":"step"' in per_step.to_json()
    # --steps scales the marks of either clock by the same factor
    scaled = per_step.scaled_to(per_step.steps // 10)
    assert scaled.reward.center.steps == [(0, 1.0), (30, 0.5)]
    assert scaled.reward.center.per == "step"


def test_episode_limit_schedules() -> None:
    assert EpisodeSchedule().limit(0) == 2000
    assert EpisodeSchedule().limit(10_000) == 2000
    grow = EpisodeSchedule(kind="growing", start=1500, increment=10)
    assert [grow.limit(k) for k in (0, 1, 3, 100)] == [1500, 1510, 1530, 2500]
    capped = EpisodeSchedule(kind="growing", start=1500, increment=10, cap=1520)
    assert [capped.limit(k) for k in (0, 1, 2, 3, 50)] == [1500, 1510, 1520, 1520, 1520]


def test_extra_terms_are_off_by_default_and_add_up_when_on() -> None:
    from torcs_lab.common.config import RunConfig
    from torcs_lab.training.reward import episode_reward

    assert RunConfig().reward.identity() == {"speed": 1.0, "lateral": 1.0, "center": 1.0,
                                             "units": "kmh"}  # the paper's reward, as hashed
    plain = episode_reward(RunConfig(), 0)
    assert plain.weights.as_dict() == {"speed": 1.0, "lateral": 1.0, "center": 1.0}
    cfg = RunConfig.model_validate({"control_hz": 25.0, "reward": {
        "progress": 0.5, "offroad": 2.0, "scale": 0.01, "center": 0.0}})
    fn = episode_reward(cfg, 0)
    obs = {"speedX": np.array([72.0]), "angle": np.array([0.0]),
           "trackPos": np.array([0.5]), "distRaced": np.array([100.0])}
    first = fn(obs)  # no previous distance: no progress term yet
    assert first == pytest.approx(0.01 * 72.0)
    # 0.8 m in one 1/25 s step = 20 m/s = 72 km/h along the track; now off the road too
    obs2 = dict(obs, distRaced=np.array([100.8]), trackPos=np.array([1.2]))
    assert fn(obs2) == pytest.approx(0.01 * (72.0 + 0.5 * 72.0 - 2.0 * 72.0))
    assert fn.weights.as_dict() == {"speed": 1.0, "lateral": 1.0, "center": 0.0,
                                    "progress": 0.5, "offroad": 2.0, "scale": 0.01}


def test_center_band_frees_the_middle_of_the_road() -> None:
    from torcs_lab.common.config import RunConfig
    from torcs_lab.training.reward import episode_reward

    band = RewardWeights(center_band=0.5)
    # inside the band no centre penalty; beyond it the paper's slope, from the band's edge
    assert ganesh_reward(100.0, 0.0, 0.3, band) == pytest.approx(100.0)
    assert ganesh_reward(100.0, 0.0, -0.5, band) == pytest.approx(100.0)
    assert ganesh_reward(100.0, 0.0, 0.8, band) == pytest.approx(100.0 - 100.0 * 0.3)
    assert ganesh_reward(100.0, 0.0, -0.8, band) == ganesh_reward(100.0, 0.0, 0.8, band)
    # at its default the term is the paper's to the bit
    for pos in (0.0, 0.1234, -0.77, 1.3):
        assert ganesh_reward(87.5, 0.2, pos, RewardWeights(center_band=0.0)) == \
            ganesh_reward(87.5, 0.2, pos, ONES)
    cfg = RunConfig.model_validate({"reward": {"center_band": 0.5}})
    assert episode_reward(cfg, 0).weights.as_dict() == {
        "speed": 1.0, "lateral": 1.0, "center": 1.0, "center_band": 0.5}
    assert cfg.config_hash() != RunConfig().config_hash()
    assert "center_band" not in RunConfig().reward.identity()  # the old runs keep their hash
    with pytest.raises(ValueError, match="center_band"):
        RunConfig.model_validate({"reward": {"center_band": 1.0}})


def test_steer_cost_prices_the_steer_action_by_speed() -> None:
    from torcs_lab.common.config import RunConfig
    from torcs_lab.training.reward import episode_reward

    w = RewardWeights(steer=1.0)
    # - w * |Vx| * u^2: a saw of +-0.5 at 150 km/h costs 37.5, a fast corner's 0.07 almost nothing
    assert ganesh_reward(150.0, 0.0, 0.0, w, steer=0.5) == pytest.approx(150.0 - 37.5)
    assert ganesh_reward(150.0, 0.0, 0.0, w, steer=-0.5) == pytest.approx(150.0 - 37.5)
    assert ganesh_reward(150.0, 0.0, 0.0, w, steer=0.07) == pytest.approx(150.0 - 0.735)
    assert ganesh_reward(-20.0, 0.0, 0.0, w, steer=1.0) == pytest.approx(-40.0)  # |Vx|
    # off by default: the action does not enter the paper's reward
    assert ganesh_reward(150.0, 0.0, 0.0, ONES, steer=0.9) == ganesh_reward(150.0, 0.0, 0.0, ONES)
    cfg = RunConfig.model_validate({"reward": {"steer": 1.0, "scale": 0.5}})
    fn = episode_reward(cfg, 0)
    obs = {"speedX": np.array([100.0]), "angle": np.array([0.0]), "trackPos": np.array([0.0])}
    assert fn(obs, np.array([0.4, 1.0, 0.0])) == pytest.approx(0.5 * (100.0 - 16.0))
    with pytest.raises(ValueError, match="action"):
        fn(obs)
    assert fn.weights.as_dict() == {"speed": 1.0, "lateral": 1.0, "center": 1.0, "scale": 0.5,
                                    "steer": 1.0}
    assert cfg.config_hash() != RunConfig().config_hash()
    assert "steer" not in RunConfig().reward.identity()  # the old runs keep their hash
    # the steer cost may be scheduled like the paper's weights
    sched = RunConfig.model_validate({"reward": {"steer": {
        "kind": "stepwise", "per": "step", "steps": [[0, 0.0], [1000, 1.0]]}}})
    assert episode_reward(sched, 0, 0).weights.steer == 0.0
    assert episode_reward(sched, 3, 1500).weights.steer == 1.0
