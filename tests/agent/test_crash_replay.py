"""The crash memory (``AgentConfig.crash_replay``): what a terminated episode copies into it,
how minibatches draw from it, that it leaves the plain replay's draw alone when off, and
that checkpoints and the native update carry it."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pydantic
import pytest
import torch
from test_ddpg import OBS, StandInEnv, make_agent, run, small_config

from torcs_lab.agent import DDPGAgent, native
from torcs_lab.agent.replay import ReplayBuffer, ReplayMirror
from torcs_lab.common.config import AgentConfig, CrashReplay


def _fill(rb: ReplayBuffer, values: range, terminated_at: int | None = None) -> None:
    for i in values:
        rb.add(np.full(2, i, np.float32), np.array([i], np.float32), float(i),
               np.full(2, i + 1, np.float32), terminated=(i == terminated_at), truncated=False)


def test_remember_last_copies_the_newest_rows_into_a_ring_of_their_own() -> None:
    rb = ReplayBuffer(6, obs_dim=2, action_dim=1, batch_size=8, crash_rows=5, crash_draw=2)
    _fill(rb, range(8), terminated_at=7)  # the ordinary ring wrapped: it holds 2..7
    rb.remember_last(3)
    assert (rb.crash_size, rb.crash_pos) == (3, 3)
    assert rb._np["obs"][6:9, 0].tolist() == [5.0, 6.0, 7.0]
    assert rb._np["terminated"][6:9, 0].tolist() == [0.0, 0.0, 1.0]
    rb.remember_last(4)  # the crash ring wraps too, oldest rows overwritten
    assert rb.crash_size == 5
    assert sorted(rb._np["obs"][6:11, 0].tolist()) == [4.0, 5.0, 6.0, 7.0, 7.0]
    rb.remember_last(100)  # never more than the ordinary ring holds
    assert rb.crash_size == 5


def test_minibatches_draw_their_last_rows_from_the_crash_memory() -> None:
    rb = ReplayBuffer(100, obs_dim=2, action_dim=1, batch_size=8, crash_rows=10, crash_draw=3)
    _fill(rb, range(50))
    plain = ReplayBuffer(100, obs_dim=2, action_dim=1, batch_size=8)
    _fill(plain, range(50))
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    # empty crash memory: the very same draw as a replay without one
    assert torch.equal(rb.sample_indices(g1), plain.sample_indices(g2))
    rb.remember_last(2)  # rows 48 and 49
    for _ in range(20):
        b = rb.sample(g1)
        assert set(b.obs[-3:, 0].tolist()) <= {48.0, 49.0}
    counts = np.zeros(50)
    for _ in range(300):
        counts += np.bincount(rb.sample(g1).obs[:5, 0].long().numpy(), minlength=50)
    assert counts.min() > 0  # the rest still uniform over the whole ordinary ring


def test_the_crash_memory_round_trips_and_must_match() -> None:
    rb = ReplayBuffer(20, obs_dim=2, action_dim=1, batch_size=8, crash_rows=6, crash_draw=2)
    _fill(rb, range(12), terminated_at=11)
    rb.remember_last(4)
    again = ReplayBuffer(20, obs_dim=2, action_dim=1, batch_size=8, crash_rows=6, crash_draw=2)
    again.load_state_dict(rb.state_dict())
    assert (again.crash_size, again.crash_pos) == (4, 4)
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert torch.equal(rb.sample(g1).obs, again.sample(g2).obs)
    with pytest.raises(ValueError, match="crash memory of 6 rows in checkpoint != 0"):
        ReplayBuffer(20, obs_dim=2, action_dim=1, batch_size=8).load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="both > 0"):
        ReplayBuffer(20, obs_dim=2, action_dim=1, batch_size=8, crash_rows=6, crash_draw=8)


def test_the_config_names_its_bounds_and_keeps_old_identities() -> None:
    assert "crash_replay" not in AgentConfig().identity()
    cfg = AgentConfig(crash_replay={"share": 0.25})  # type: ignore[arg-type]
    assert cfg.crash_replay == CrashReplay(share=0.25, window=20, size=20_000)
    assert cfg.identity()["crash_replay"] == {"share": 0.25, "window": 20, "size": 20_000}
    assert CrashReplay(share=0.01).rows(32) == 1 and CrashReplay(share=0.99).rows(32) == 31
    for bad, field in (({"share": 1.0}, "share"), ({"window": 0}, "window"),
                       ({"size": -1}, "size"), ({"shares": 0.2}, "shares")):
        with pytest.raises(pydantic.ValidationError, match=field):
            AgentConfig(crash_replay=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(("n_step", "mirrored"), [(1, False), (3, False), (1, True)])
def test_a_terminated_episode_keeps_its_last_window(n_step: int, mirrored: bool) -> None:
    cfg = small_config(n_step=n_step, crash_replay={"share": 0.25, "window": 4, "size": 50})
    agent = make_agent(cfg)
    if mirrored:
        agent.mirror = ReplayMirror(np.arange(OBS), -np.ones(OBS, np.float32),
                                    np.ones(3, np.float32))
    a = np.zeros(3, np.float32)
    agent.episode_start()
    for t in range(6):  # a truncated episode: nothing kept
        agent.observe(np.full(OBS, t, np.float32), a, 0.0, np.zeros(OBS, np.float32),
                      False, t == 5)
    assert agent.buffer.crash_size == 0
    agent.episode_start()
    for t in range(10):  # then one that crashes at its 10th step
        agent.observe(np.full(OBS, 100 + t, np.float32), a, 0.0, np.zeros(OBS, np.float32),
                      t == 9, False)
    per_step = 2 if mirrored else 1
    buf = agent.buffer
    kept = buf._np["obs"][buf.capacity:buf.capacity + buf.crash_size, 0]
    assert buf.crash_size == 4 * per_step
    assert sorted(set(np.abs(kept).tolist())) == [106.0, 107.0, 108.0, 109.0]
    agent.episode_start()
    for t in range(2):  # a crash after two steps keeps those two only
        agent.observe(np.full(OBS, 200 + t, np.float32), a, 0.0, np.zeros(OBS, np.float32),
                      t == 1, False)
    assert buf.crash_size == 6 * per_step


class CrashingEnv(StandInEnv):
    """The named stand-in env of test_ddpg, ending every 7th step terminated (a crash)."""

    def step(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        x, r, _, _ = super().step(a)
        return x, r, self.t % 7 == 0, False


CRASH_CFG = dict(crash_replay={"share": 0.25, "window": 3, "size": 40})


def test_checkpoints_continue_with_the_crash_memory(tmp_path: Path) -> None:
    agent = make_agent(small_config(**CRASH_CFG), seed=1)
    env = CrashingEnv(2)
    _, _, state = run(agent, env, 70)
    assert agent.buffer.crash_size > 0
    agent.save(tmp_path / "a.pt", include_replay=True)
    env_at_save, state_at_save = copy.deepcopy(env), copy.deepcopy(state)
    _, m_ref, _ = run(agent, env, 30, state)
    loaded = DDPGAgent.load(tmp_path / "a.pt")
    assert loaded.buffer.crash_size > 0
    _, m_loaded, _ = run(loaded, env_at_save, 30, state_at_save)
    assert m_loaded == m_ref


def _metrics(ms: list[dict[str, float]]) -> np.ndarray:
    return np.array([[m["critic_loss"], m["actor_loss"], m["q_mean"]] for m in ms])


@pytest.mark.skipif(native.load() is None, reason=f"native update: {native.status()[1]}")
def test_the_native_update_draws_the_same_crash_rows_as_autograd() -> None:
    cfg = small_config(warmup_steps=20, **CRASH_CFG)
    a, b = (make_agent(cfg, seed=3, impl=impl) for impl in ("native", "autograd"))
    assert a.update_backend == "native"
    _, ma, _ = run(a, CrashingEnv(5), 80)
    _, mb, _ = run(b, CrashingEnv(5), 80)
    assert a.buffer.crash_size == b.buffer.crash_size > 0
    assert len(ma) == len(mb) > 0
    np.testing.assert_allclose(_metrics(ma), _metrics(mb), rtol=2e-4, atol=1e-6)


def test_a_share_that_follows_the_crashes_is_named_and_bounded() -> None:
    plain = CrashReplay(share=0.5)
    assert plain.follow is None and "follow" not in plain.identity()
    following = CrashReplay(share=0.5, follow=10)
    assert following.identity()["follow"] == 10
    # share x crash rate of the batch, rounded: none once the episodes stop crashing
    assert [following.rows_following(32, r) for r in (1.0, 0.5, 0.2, 0.05, 0.0)] == [
        16, 8, 3, 1, 0]
    assert CrashReplay(share=0.99, follow=5).rows_following(32, 1.0) == 31
    with pytest.raises(pydantic.ValidationError, match="follow"):
        CrashReplay(follow=0)


def test_the_draw_can_change_and_at_none_is_the_plain_draw() -> None:
    rb = ReplayBuffer(100, obs_dim=2, action_dim=1, batch_size=8, crash_rows=10, crash_draw=3)
    _fill(rb, range(50))
    rb.remember_last(2)  # rows 48 and 49
    plain = ReplayBuffer(100, obs_dim=2, action_dim=1, batch_size=8)
    _fill(plain, range(50))
    rb.set_crash_draw(0)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    assert torch.equal(rb.sample_indices(g1), plain.sample_indices(g2))
    rb.set_crash_draw(1)
    for _ in range(20):
        b = rb.sample(g1)
        assert b.obs[-1, 0].item() in {48.0, 49.0}
    assert (b.obs[:-1, 0] < 48).any()  # the other seven from the ordinary ring
    for bad in (-1, 4):
        with pytest.raises(ValueError, match="must be 0 to 3"):
            rb.set_crash_draw(bad)


def _episode(agent: DDPGAgent, crash: bool, steps: int = 3) -> None:
    a = np.zeros(3, np.float32)
    agent.episode_start()
    for t in range(steps):
        last = t == steps - 1
        agent.observe(np.full(OBS, t, np.float32), a, 0.0, np.zeros(OBS, np.float32),
                      crash and last, not crash and last)


def test_the_draw_follows_the_recent_episodes_crashes(tmp_path: Path) -> None:
    cfg = small_config(batch_size=16,
                       crash_replay={"share": 0.5, "window": 2, "size": 50, "follow": 4})
    agent = make_agent(cfg)
    assert agent.buffer.crash_draw == 8  # before any episode: the most
    draws = []
    for crash in (True, False, False, True, False, False, False, False):
        _episode(agent, crash)
        draws.append(agent.buffer.crash_draw)
    # the crash rate of the last four episodes: 1, 1/2, 1/3, 2/4, 1/4, 1/4, 1/4, 0
    assert draws == [8, 4, 3, 4, 2, 2, 2, 0]
    _episode(agent, True)
    agent.save(tmp_path / "a.pt")
    loaded = DDPGAgent.load(tmp_path / "a.pt")
    assert loaded.buffer.crash_draw == agent.buffer.crash_draw == 2
    _episode(agent, True)
    _episode(loaded, True)
    assert loaded.buffer.crash_draw == agent.buffer.crash_draw == 4
    # a fixed share never moves
    fixed = make_agent(small_config(batch_size=16,
                                    crash_replay={"share": 0.5, "window": 2, "size": 50}))
    for crash in (True, False, False, False, False):
        _episode(fixed, crash)
    assert fixed.buffer.crash_draw == 8


class SometimesCrashingEnv(StandInEnv):
    """The named stand-in env of test_ddpg whose every third episode crashes at its 7th step
    (the others run to its 25-step limit)."""

    def __init__(self, seed: int) -> None:
        super().__init__(seed)
        self.episode = 0

    def reset(self) -> np.ndarray:
        self.episode += 1
        return super().reset()

    def step(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        x, r, _, _ = super().step(a)
        crash = self.episode % 3 == 0 and self.t == 7
        return x, r, crash, not crash and self.t >= 25


def test_checkpoints_continue_with_a_share_that_follows(tmp_path: Path) -> None:
    follow = {"crash_replay": {"share": 0.5, "window": 3, "size": 40, "follow": 2}}
    agent = make_agent(small_config(**follow), seed=1)
    env = SometimesCrashingEnv(2)
    assert agent.buffer.crash_draw == 8  # the most, until an episode has ended
    _, _, state = run(agent, env, 30)
    draws = set()
    for _ in range(10):
        _, _, state = run(agent, env, 12, state)
        draws.add(agent.buffer.crash_draw)
    assert draws == {0, 4}  # 16 rows x 0.5 x (0 or 1 of the last 2 episodes crashed)
    agent.save(tmp_path / "a.pt", include_replay=True)
    env_at_save, state_at_save = copy.deepcopy(env), copy.deepcopy(state)
    _, m_ref, _ = run(agent, env, 30, state)
    loaded = DDPGAgent.load(tmp_path / "a.pt")
    _, m_loaded, _ = run(loaded, env_at_save, 30, state_at_save)
    assert m_loaded == m_ref
