"""Training episodes that start along the lap (``random_start``): which episodes, how far
the scripted lead-in goes on the real TORCS, and what the trainer keeps of them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torcs_lab.common.config import RunConfig
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.lead_in import (
    LEAD_IN_KMH,
    RandomStart,
    agent_best_lap,
    agent_laps,
    lap_length_m,
    lead_in,
)
from torcs_lab.training.parts import episode_seed, make_env, make_observation_builder
from torcs_lab.training.trainer import DDPGTrainer

TRAINING_TRACKS = ["g-track-1", "forza", "aalborg", "alpine-1", "wheel-1"]


def _config(**kw: object) -> RunConfig:
    return RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": 300, "seed": 4, "control_hz": 10.0,
        "episode": {"max_steps": 100},
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000,
                  "actor_hidden": [32, 32], "critic_hidden": [32, 32]}, **kw})


def test_which_episodes_start_along_the_lap_and_how_far() -> None:
    lap = 2057.6
    assert all(RandomStart(_config()).plan(k, lap) is None for k in range(50))  # off
    always = RandomStart(_config(random_start=1.0))
    plans = [always.plan(k, lap) for k in range(200)]
    assert all(p is not None for p in plans)
    dist = np.array([p.distance_m for p in plans])  # type: ignore[union-attr]
    speed = np.array([p.target_kmh for p in plans])  # type: ignore[union-attr]
    assert dist.min() >= 0.0 and dist.max() <= lap and 0.4 * lap < dist.mean() < 0.6 * lap
    assert speed.min() >= LEAD_IN_KMH[0] and speed.max() <= LEAD_IN_KMH[1]
    # from the seed and the episode alone: a resumed run draws the same lead-in
    again = always.plan(7, lap)
    assert again is not None and again.distance_m == plans[7].distance_m  # type: ignore[union-attr]
    half = [RandomStart(_config(random_start=0.5)).plan(k, lap) for k in range(400)]
    assert 150 < sum(p is not None for p in half) < 250
    assert always.plan(0, float("nan")) is None  # a lap of unknown length: the grid


def test_an_episode_counts_only_the_laps_the_agent_drove() -> None:
    info = {"laps": 3, "lap_times": [40.0, 38.0, 36.5], "best_lap": 36.5}
    assert (agent_laps(info, -1), agent_best_lap(info, -1)) == (3, 36.5)  # from the grid
    # one crossing in the lead-in, then the agent: the lap it took over in is not its own
    assert (agent_laps(info, 1), agent_best_lap(info, 1)) == (2, 36.5)
    assert (agent_laps(info, 2), agent_best_lap(info, 2)) == (1, None)
    assert agent_best_lap({"laps": 0, "lap_times": [], "best_lap": None}, -1) is None


def test_random_start_is_a_checked_option_of_its_own() -> None:
    assert _config(random_start=0.5).config_hash() != _config().config_hash()
    # off by default and left out of the hash then: earlier runs keep theirs
    assert "random_start" not in _config().identity()
    with pytest.raises(ValueError, match="random_start"):
        _config(random_start=1.5)


@pytest.mark.torcs
def test_the_lead_in_takes_the_car_round_every_training_track(torcs_robot: None) -> None:
    """The scripted lead-in (firmer steering, slowing for the road it sees) drives a whole
    lap of each of the paper's five training tracks on the road, at both ends of its
    speed range: wherever a lead-in stops, the agent takes over on the road."""
    cfg = _config(tracks=TRAINING_TRACKS, random_start=1.0)
    starts = RandomStart(cfg)
    env = make_env(cfg)
    try:
        for k, track in enumerate(TRAINING_TRACKS):
            lap = lap_length_m(track)
            plan = starts.plan(k, lap)
            assert plan is not None
            plan.distance_m = 0.98 * lap
            plan.target_kmh = LEAD_IN_KMH[k % 2]
            obs, info = env.reset(seed=episode_seed(cfg.seed, k), options={"track": track})
            start = float(obs["distRaced"][0])
            handover = lead_in(env, obs, info, plan)
            assert handover is not None, track
            got = float(handover.obs["distRaced"][0]) - start
            assert got == pytest.approx(plan.distance_m, abs=10.0), track
            assert abs(float(handover.obs["trackPos"][0])) < 0.9, track
            assert float(handover.obs["speedX"][0]) > 0.5 * LEAD_IN_KMH[0], track
    finally:
        env.close()


@pytest.mark.torcs
def test_training_episodes_start_where_the_lead_in_hands_over(torcs_robot: None,
                                                              tmp_path: Path) -> None:
    """On the real TORCS: the budget counts the agent's steps only, the replay's first row
    of each episode is the handover's observation (the car already moving), and the
    episode's distance is the agent's own."""
    from torcs_lab.agent import DDPGAgent

    cfg = _config(random_start=1.0)
    trainer = DDPGTrainer(device="cpu")
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    trainer.train(cfg, ctx)
    eps = ctx.episodes
    assert sum(e.length for e in eps) == cfg.steps
    assert trainer.last_stats.lead_in_steps > 0
    assert sum(e.lead_in_steps for e in eps) == trainer.last_stats.lead_in_steps
    assert all(e.lead_in_steps > 0 for e in eps)  # p = 1: every episode had one
    agent = DDPGAgent.load(ckpt.agent_path(tmp_path, ckpt.LATEST))
    obs = agent.buffer._np["obs"][:agent.buffer.size]
    speed = obs[:, make_observation_builder(cfg).names.index("speedX")]
    firsts = np.cumsum([0] + [e.length for e in eps[:-1]])
    assert all(RandomStart(cfg).plan(e.index, lap_length_m(e.track)) for e in eps)
    assert (speed[firsts] > 0.05).all()  # on the grid the first reading is at a standstill
    for e in eps:  # the agent's own metres (at most ~100 km/h at 10 Hz), not the lead-in's
        assert 0.0 <= e.distance_m < 3.0 * e.length + 10.0
