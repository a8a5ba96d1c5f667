"""A LayerNorm critic (``AgentConfig.critic_norm = "layer"``): its Q is bounded by its output
layer, it trains on the autograd update, and it round-trips through a checkpoint.

The transitions are random rows on tiny networks: these tests are about the network and
the learning rule, not about driving.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydantic
import pytest
import torch
from test_config_networks import HASHES_BEFORE_TD3
from test_td3 import assert_same, make_agent, observe_random, tiny_config
from torch import nn

from torcs_lab.agent import DDPGAgent
from torcs_lab.agent.networks import Critic
from torcs_lab.common.config import AgentConfig, RunConfig


def test_the_papers_critic_keeps_its_modules_and_keys() -> None:
    plain = Critic(29, 3, [300, 600])
    assert list(plain.state_dict()) == ["l1.weight", "l1.bias", "l2.weight", "l2.bias",
                                        "out.weight", "out.bias"]
    assert not any(isinstance(m, nn.LayerNorm) for m in plain.modules())


def test_layer_norm_before_each_hidden_activation() -> None:
    c = Critic(29, 3, [64, 32, 16], norm="layer")
    norms = [m for m in c.modules() if isinstance(m, nn.LayerNorm)]
    assert [n.normalized_shape for n in norms] == [(64,), (32,), (16,)]
    assert c(torch.randn(5, 29), torch.rand(5, 3)).shape == (5, 1)
    with pytest.raises(ValueError, match="critic_norm 'batch'; allowed: none, layer"):
        Critic(29, 3, norm="batch")


def test_a_normed_critics_value_is_bounded_by_its_output_layer() -> None:
    """Why the option exists: far outside what it was trained on (here inputs x1e4) the
    paper's critic extrapolates linearly; the normed one's features have norm at most
    sqrt(width) x max|gain| + |bias|, so |Q| stays under that times |w_out| + |b_out|."""
    torch.manual_seed(0)
    obs, act = torch.randn(64, 29), torch.rand(64, 3)
    plain, normed = Critic(29, 3, [64, 32]), Critic(29, 3, [64, 32], norm="layer")
    width = 32
    bound = float(normed.out.weight.norm() * width ** 0.5 + normed.out.bias.abs())
    for scale in (1.0, 1e2, 1e4):
        assert normed(obs * scale, act).abs().max() <= bound
    grow = plain(obs * 1e4, act).abs().max() / plain(obs, act).abs().max()
    assert grow > 100  # ReLU networks are positively homogeneous far out


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("impl", ["fused", "native", "python", "autograd"])
def test_the_agent_trains_it_on_the_autograd_update(impl: str, twin: bool) -> None:
    agent = make_agent(tiny_config(critic_norm="layer", twin_critics=twin), impl=impl)
    assert agent._fused is None and agent.update_impl == "autograd"
    assert agent.update_backend == ("autograd (td3 options)" if twin else
                                    "autograd (critic norm)")
    critics = [agent.critic, agent.critic_target] + (
        [agent.critic2, agent.critic2_target] if twin else [])
    for net in critics:
        assert sum(isinstance(m, nn.LayerNorm) for m in net.modules()) == 2  # type: ignore
    observe_random(agent, 100)
    gain = agent.critic.act1[0].weight.detach().clone()
    losses = [agent.update() for _ in range(200)]
    assert all(m is not None and np.isfinite(list(m.values())).all() for m in losses)
    # the norm's gain is a parameter of the critic and learns with it
    assert not torch.equal(gain, agent.critic.act1[0].weight)


def test_save_load_round_trip_goes_on_bit_for_bit(tmp_path: Path) -> None:
    agent = make_agent(tiny_config(critic_norm="layer"), seed=3)
    observe_random(agent, 80)
    for _ in range(40):
        agent.update()
    agent.save(tmp_path / "ln.pt", include_replay=True)
    loaded = DDPGAgent.load(tmp_path / "ln.pt")
    assert loaded.config == agent.config
    assert loaded.update_backend == "autograd (critic norm)"
    for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt",
                 "critic_opt"):
        assert_same(getattr(agent, name).state_dict(), getattr(loaded, name).state_dict(),
                    name)
    assert [agent.update() for _ in range(5)] == [loaded.update() for _ in range(5)]


@pytest.mark.parametrize("data,digest", HASHES_BEFORE_TD3)
def test_the_default_keeps_the_config_hash(data: dict, digest: str) -> None:
    agent = data.get("agent", {})
    assert RunConfig.model_validate(
        {**data, "agent": {**agent, "critic_norm": "none"}}).config_hash() == digest
    assert RunConfig.model_validate(
        {**data, "agent": {**agent, "critic_norm": "layer"}}).config_hash() != digest


def test_a_bad_value_names_the_key() -> None:
    with pytest.raises(pydantic.ValidationError) as e:
        AgentConfig(critic_norm="batch")
    assert [err["loc"][0] for err in e.value.errors()] == ["critic_norm"]
