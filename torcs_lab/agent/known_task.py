"""Correctness check of the agent on a known task: gymnasium ``Pendulum-v1``.

The same ``DDPGAgent`` code that drives TORCS learns to swing up the pendulum. A random or
untrained policy scores about -1200 to -1500 per 200-step episode; a working DDPG reaches
about -150 (SB3's DDPG reaches about -152 after 20,000 steps). The bar of issue #3: the
deterministic policy's mean return over 10 evaluation episodes >= -250 within 30,000 steps,
for at least 2 of 3 seeds (``torcs-lab bench learn``; the test suite runs a shorter check).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from torcs_lab.agent.ddpg import DDPGAgent
from torcs_lab.common.config import AgentConfig, NoiseConfig

PENDULUM_BAR = -250.0


def pendulum_config(**overrides: object) -> AgentConfig:
    """The DDPG settings used on Pendulum: the paper's networks (300/400 actor with
    LayerNorm, 300/600 critic), with Pendulum-sized step sizes (tau 0.005, both learning
    rates 1e-3, batch 64) and constant Gaussian action noise of std 0.2 (range is +-2)."""
    cfg = AgentConfig(gamma=0.99, tau=0.005, actor_lr=1e-3, critic_lr=1e-3, batch_size=64,
                     buffer_size=100_000, warmup_steps=1_000,
                     noise=NoiseConfig(kind="gaussian", theta=[0.15], mu=[0.0], sigma=[0.2],
                                       decay_steps=0, floor=1.0))
    return AgentConfig.model_validate(cfg.model_dump() | overrides)


@dataclass
class PendulumResult:
    seed: int
    steps: int
    eval_returns: list[float]
    train_returns: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    updates: int = 0

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.eval_returns))


def evaluate(agent: DDPGAgent, env_seed: int, episodes: int = 10) -> list[float]:
    """Returns of the deterministic policy over ``episodes`` Pendulum episodes."""
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=env_seed + i)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs.astype(np.float32), explore=False))
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


def train_pendulum(seed: int = 0, steps: int = 30_000, eval_episodes: int = 10,
                   config: AgentConfig | None = None, device: str = "cpu",
                   update_impl: str = "fused",
                   progress: Callable[[int, float | None], None] | None = None) -> PendulumResult:
    """Train on Pendulum-v1 for ``steps`` env steps (one update per step after warm-up), then
    evaluate the deterministic policy on ``eval_episodes`` unseen episodes.

    ``progress(step, last_episode_return)`` is called after every episode.
    """
    import gymnasium as gym

    cfg = config if config is not None else pendulum_config()
    env = gym.make("Pendulum-v1")
    space = env.action_space
    agent = DDPGAgent(env.observation_space.shape[0], space.low, space.high, cfg,
                      device=device, seed=seed, update_impl=update_impl)
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    obs = obs.astype(np.float32)
    agent.episode_start()
    ep_ret, train_returns = 0.0, []
    for _ in range(steps):
        action = agent.act(obs)
        nxt, r, term, trunc, _ = env.step(action)
        nxt = nxt.astype(np.float32)
        agent.observe(obs, action, float(r), nxt, term, trunc)
        agent.update()
        ep_ret += float(r)
        obs = nxt
        if term or trunc:
            train_returns.append(ep_ret)
            if progress is not None:
                progress(agent.total_steps, ep_ret)
            ep_ret = 0.0
            obs, _ = env.reset()
            obs = obs.astype(np.float32)
            agent.episode_start()
    env.close()
    wall = time.perf_counter() - t0
    returns = evaluate(agent, env_seed=10_000 + seed, episodes=eval_episodes)
    return PendulumResult(seed=seed, steps=steps, eval_returns=returns,
                          train_returns=train_returns, wall_s=wall, updates=agent.updates)
