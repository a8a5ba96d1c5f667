"""TD3's options of the agent (twin critics, delayed policy updates, target policy smoothing;
Fujimoto et al. 2018): the update they make, checkpoints and in-memory rollback.

The transitions are random rows on tiny networks: these tests are about the learning rule.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from torcs_lab.agent import DDPGAgent
from torcs_lab.agent.files import AgentFileError
from torcs_lab.common.config import AgentConfig
from torcs_lab.common.control import OUTPUT_ACTIVATIONS

LOW = np.array([-1.0, 0.0, 0.0], np.float32)
HIGH = np.array([1.0, 1.0, 1.0], np.float32)
OBS = 5

TD3 = dict(twin_critics=True, policy_delay=2, target_noise=0.2)
VARIANTS = {"ddpg": {}, "twin": dict(twin_critics=True), "td3": TD3}


def tiny_config(**kw: Any) -> AgentConfig:
    base: dict[str, Any] = dict(actor_hidden=[16, 12], critic_hidden=[16, 12], batch_size=8,
                                buffer_size=300, warmup_steps=0, tau=0.05)
    base.update(kw)
    return AgentConfig(**base)


def make_agent(cfg: AgentConfig, seed: int = 0, impl: str = "fused") -> DDPGAgent:
    return DDPGAgent(OBS, LOW, HIGH, cfg, output_activations=OUTPUT_ACTIVATIONS, seed=seed,
                     update_impl=impl)


def observe_random(agent: DDPGAgent, n: int, seed: int = 0) -> None:
    """``n`` random transitions (about one in ten terminal)."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        agent.observe(rng.standard_normal(OBS).astype(np.float32), rng.random(3),
                      float(rng.standard_normal()), rng.standard_normal(OBS).astype(np.float32),
                      terminated=bool(rng.random() < 0.1), truncated=False)


def flat(net: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in net.parameters()]).clone()


def assert_same(a: Any, b: Any, where: str = "state") -> None:
    """``a`` and ``b`` equal bit for bit (nested dicts, lists, tensors, numbers)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), where
    else:
        assert a == b, where


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_smoke_losses_finite_and_the_actor_waits_for_policy_delay(variant: str) -> None:
    kw = VARIANTS[variant]
    agent = make_agent(tiny_config(**kw))
    delay = agent.config.policy_delay
    assert agent.update_backend == ("autograd (td3 options)" if kw else
                                    agent._fused.backend)  # type: ignore[union-attr]
    assert (agent.critic2 is not None) == bool(kw.get("twin_critics"))
    observe_random(agent, 100)
    for i in range(1, 301):
        actor, actor_t, critic = flat(agent.actor), flat(agent.actor_target), flat(agent.critic)
        m = agent.update()
        assert m is not None and all(np.isfinite(v) for v in m.values())
        moved = i % delay == 0
        expected = {"critic_loss", "q_mean"} | ({"critic2_loss"} if agent.critic2 else set()) \
            | ({"actor_loss"} if moved else set())
        assert set(m) == expected, i
        assert not torch.equal(critic, flat(agent.critic))  # the critic learns every time
        assert torch.equal(actor, flat(agent.actor)) != moved, i
        assert torch.equal(actor_t, flat(agent.actor_target)) != moved, i
    assert agent.updates == 300


def test_td3_options_override_the_requested_update() -> None:
    for impl in ("fused", "python", "autograd"):
        agent = make_agent(tiny_config(policy_delay=3), impl=impl)
        assert agent._fused is None and agent.update_impl == "autograd"
        assert agent.update_backend == "autograd (td3 options)"
    assert make_agent(tiny_config(), impl="autograd").update_backend == "autograd"


def test_twin_critics_start_apart_and_leave_ddpgs_init_alone() -> None:
    ddpg, twin = make_agent(tiny_config()), make_agent(tiny_config(**TD3))
    assert torch.equal(flat(ddpg.actor), flat(twin.actor))
    assert torch.equal(flat(ddpg.critic), flat(twin.critic))
    assert twin.critic2 is not None and twin.critic2_target is not None
    assert not torch.equal(flat(twin.critic), flat(twin.critic2))
    assert torch.equal(flat(twin.critic2), flat(twin.critic2_target))
    assert all(not p.requires_grad for p in twin.critic2_target.parameters())


def _spread_targets(agent: DDPGAgent) -> None:
    """Give the target critics different, sizeable output layers, so that which of the two
    is smaller changes from row to row."""
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for net in (agent.critic_target, agent.critic2_target):
            assert net is not None
            net.out.weight.copy_(3.0 * torch.randn(net.out.weight.shape, generator=g))
            net.out.bias.fill_(1.0)


def test_twin_td_target_is_reward_plus_discounted_min_of_target_critics() -> None:
    agent = make_agent(tiny_config(twin_critics=True, gamma=0.9, batch_size=8))
    observe_random(agent, 40)
    _spread_targets(agent)
    g = torch.Generator().manual_seed(3)
    next_obs = torch.randn(8, OBS, generator=g)
    reward = torch.randn(8, 1, generator=g)
    terminated = torch.tensor([[0.0], [1.0], [0.0], [0.0], [1.0], [0.0], [0.0], [0.0]])
    with torch.no_grad():
        a_next = agent.actor_target(next_obs)
        q1 = agent.critic_target(next_obs, a_next)
        q2 = agent.critic2_target(next_obs, a_next)  # type: ignore[misc]
    assert (q1 < q2).any() and (q2 < q1).any()  # the minimum picks from both
    expected = reward + 0.9 * (1.0 - terminated) * torch.minimum(q1, q2)
    torch.testing.assert_close(agent._td_target(reward, next_obs, terminated), expected,
                               rtol=1e-6, atol=1e-6)

    # and the update regresses both critics on that target: the batch it will draw, the
    # critics before it
    gen = torch.Generator()
    gen.set_state(agent._gen.get_state())
    b = copy.deepcopy(agent.buffer.sample(gen))
    critic, critic2 = copy.deepcopy(agent.critic), copy.deepcopy(agent.critic2)
    with torch.no_grad():
        a_next = agent.actor_target(b.next_obs)
        q_next = torch.minimum(agent.critic_target(b.next_obs, a_next),
                               agent.critic2_target(b.next_obs, a_next))  # type: ignore[misc]
        y = b.reward + 0.9 * (1.0 - b.terminated) * q_next
        loss1 = torch.mean((critic(b.obs, b.action) - y) ** 2).item()
        loss2 = torch.mean((critic2(b.obs, b.action) - y) ** 2).item()  # type: ignore[misc]
    m = agent.update()
    assert m is not None
    assert m["critic_loss"] == pytest.approx(loss1, rel=1e-5)
    assert m["critic2_loss"] == pytest.approx(loss2, rel=1e-5)


def test_target_noise_is_clipped_and_stays_in_the_action_bounds() -> None:
    agent = make_agent(tiny_config(target_noise=5.0, target_noise_clip=0.3))
    seen: list[torch.Tensor] = []
    forward = agent.critic_target.forward
    agent.critic_target.forward = lambda s, a: (seen.append(a), forward(s, a))[1]  # type: ignore[method-assign]
    next_obs = torch.randn(64, OBS)
    agent._td_target(torch.zeros(64, 1), next_obs, torch.zeros(64, 1))
    (a,) = seen
    mu = agent.actor_target(next_obs).detach()
    assert (a - mu).abs().max() <= 0.3 + 1e-6 and not torch.equal(a, mu)
    assert torch.all(a >= torch.from_numpy(LOW)) and torch.all(a <= torch.from_numpy(HIGH))
    # noise this wide is mostly cut at the clip: at least one dim of most rows sits there
    assert ((a - mu).abs() > 0.3 - 1e-6).float().mean() > 0.3


def test_save_load_round_trip_of_a_td3_agent(tmp_path: Path) -> None:
    agent = make_agent(tiny_config(**TD3), seed=4)
    observe_random(agent, 80)
    for _ in range(61):  # odd: the file is saved between the critics' and the actor's turn
        agent.update()
    agent.save(tmp_path / "td3.pt", include_replay=True)
    loaded = DDPGAgent.load(tmp_path / "td3.pt")
    assert loaded.config == agent.config and loaded.update_backend == "autograd (td3 options)"
    assert loaded.meta["saved_update_backend"] == "autograd (td3 options)"
    for name in ("actor", "critic", "critic2", "actor_target", "critic_target",
                 "critic2_target", "actor_opt", "critic_opt", "critic2_opt"):
        assert_same(getattr(agent, name).state_dict(), getattr(loaded, name).state_dict(),
                    name)
    assert_same(agent._target_noise_gen.get_state(),  # type: ignore[union-attr]
                loaded._target_noise_gen.get_state())  # type: ignore[union-attr]
    assert loaded.updates == agent.updates == 61
    obs = np.linspace(-1, 1, OBS, dtype=np.float32)
    assert np.array_equal(agent.act(obs, explore=False), loaded.act(obs, explore=False))
    assert np.array_equal(agent.act(obs), loaded.act(obs))
    # it goes on as the original does, bit for bit (replay, target noise, the delay's phase)
    assert [agent.update() for _ in range(5)] == [loaded.update() for _ in range(5)]


def test_ddpg_checkpoint_without_td3_keys_still_loads(tmp_path: Path) -> None:
    agent = make_agent(tiny_config(), impl="autograd")
    observe_random(agent, 30)
    agent.update()
    agent.save(tmp_path / "new.pt")
    st = torch.load(tmp_path / "new.pt", weights_only=True)
    for key in ("critic2", "critic2_target", "critic2_opt", "target_noise_rng"):
        assert st.pop(key) is None
    torch.save(st, tmp_path / "old.pt")  # as written before the options existed
    loaded = DDPGAgent.load(tmp_path / "old.pt")
    assert loaded.critic2 is None and loaded.updates == 1
    assert_same(agent.critic.state_dict(), loaded.critic.state_dict())
    # a TD3 config whose file lacks the second critic does not fit
    st["config"] = tiny_config(twin_critics=True).model_dump(mode="json")
    torch.save(st, tmp_path / "twin.pt")
    with pytest.raises(AgentFileError, match="incomplete or does not fit"):
        DDPGAgent.load(tmp_path / "twin.pt")


def test_snapshot_rollback_returns_a_td3_agent_bit_for_bit() -> None:
    agent = make_agent(tiny_config(**TD3), seed=2)
    observe_random(agent, 60, seed=1)
    for _ in range(9):
        agent.update()
    before = copy.deepcopy(agent.state_dict(include_replay=True))
    snap = agent.snapshot(rows_ahead=20)

    def episode() -> list[dict[str, float] | None]:
        rng = np.random.default_rng(5)
        out = []
        for _ in range(15):  # odd: the delay's phase differs at the end
            agent.act(rng.standard_normal(OBS).astype(np.float32))
            observe_random(agent, 1, seed=int(rng.integers(1 << 30)))
            out.append(agent.update())
        return out

    first = episode()
    assert agent._target_noise_gen.get_state().ne(  # type: ignore[union-attr]
        before["target_noise_rng"]).any()
    agent.rollback(snap)
    assert_same(before, agent.state_dict(include_replay=True))
    assert episode() == first
