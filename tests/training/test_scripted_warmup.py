"""Replay warm-up from the scripted driver (``scripted_warmup_steps``): the run's first
episodes are the scripted driver's, on the real TORCS, stored in the replay; then the agent
drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torcs_lab.common.config import RunConfig
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.parts import episode_seed, make_env
from torcs_lab.training.trainer import DDPGTrainer
from torcs_lab.training.warmup import SPEED_RANGE_KMH, ScriptedWarmup

pytestmark = pytest.mark.torcs

NOISE_2D = {"theta": [0.6, 0.15], "mu": [0.0, 0.0], "sigma": [0.3, 0.3]}


def _config(**kw: object) -> RunConfig:
    return RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": 300, "seed": 4, "episode": {"max_steps": 100},
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000,
                  **({"noise": NOISE_2D} if kw.get("pedals") == "one" else {})}, **kw})


def test_which_episodes_are_scripted_and_at_what_speed() -> None:
    w = ScriptedWarmup(_config(scripted_warmup_steps=150))
    first, again = w.episode(0, 0), w.episode(0, 0)
    assert first is not None and again is not None
    assert first.target_kmh == again.target_kmh  # from seed and episode: a resume agrees
    assert SPEED_RANGE_KMH[0] <= first.target_kmh <= SPEED_RANGE_KMH[1]
    assert w.episode(1, 100).target_kmh != first.target_kmh  # type: ignore[union-attr]
    assert w.episode(2, 149) is not None and w.episode(2, 150) is None
    assert ScriptedWarmup(_config()).episode(0, 0) is None  # off by default


@pytest.mark.parametrize("pedals", ["separate", "one"])
def test_the_first_episodes_in_the_replay_are_the_scripted_drivers(
        torcs_robot: None, tmp_path: Path, pedals: str) -> None:
    from torcs_lab.agent import DDPGAgent
    from torcs_lab.training.parts import make_observation_builder

    cfg = _config(scripted_warmup_steps=150, pedals=pedals)
    DDPGTrainer(device="cpu").train(cfg, LocalRunContext(checkpoint_dir=tmp_path))
    agent = DDPGAgent.load(ckpt.agent_path(tmp_path, ckpt.LATEST))
    stored = agent.buffer._np["action"][:agent.buffer.size]
    # drive episode 0 again, scripted, on a fresh TORCS: the same actions (lockstep TORCS
    # is deterministic)
    env = make_env(cfg)
    builder = make_observation_builder(cfg)
    try:
        obs, _ = env.reset(seed=episode_seed(cfg.seed, 0), options={"track": "g-track-1"})
        driver = ScriptedWarmup(cfg).episode(0, 0)
        assert driver is not None
        expected = []
        for _ in range(100):
            a = driver.act(obs)
            expected.append(a)
            obs, _, done, _, _ = env.step(a)
            builder.build(obs)
            if done:
                break
    finally:
        env.close()
    n = len(expected)
    np.testing.assert_allclose(stored[:n], np.array(expected), atol=1e-6)
    assert stored.shape[1] == (2 if pedals == "one" else 3)
    assert agent.buffer.size == 300  # all 3 episodes stored, scripted or not
