"""``DDPGAgent.update(background=True)``: the native backend's own thread runs the update (and
then every actor forward pass) while the caller stores transitions. The same minibatches and
arithmetic as ``update()``: a run is bitwise the same either way, whatever the caller does
between the two (act, observe, snapshot, rollback, state_dict, save/load)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_ddpg import StandInEnv, make_agent, small_config

from torcs_lab.agent import DDPGAgent, native
from torcs_lab.common.config import NoiseConfig

needs_native = pytest.mark.skipif(native.load() is None,
                                  reason=f"native update: {native.status()[1]}")


def _drive(agent: DDPGAgent, steps: int, background: bool, seed: int = 0) -> list[np.ndarray]:
    """The trainer's order with the thread: act, start the update, step, observe."""
    env = StandInEnv(seed=seed)
    obs = env.reset()
    agent.episode_start()
    actions = []
    for _ in range(steps):
        a = agent.act(obs)
        actions.append(a)
        agent.update(background=background)
        nxt, r, term, trunc = env.step(a)
        agent.observe(obs, a, r, nxt, term, trunc)
        obs = nxt
        if term or trunc:
            obs = env.reset()
            agent.episode_start()
    return actions


def _same_state(a: DDPGAgent, b: DDPGAgent) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    for part in ("actor", "critic", "actor_target", "critic_target"):
        for name in sa[part]:
            assert torch.equal(sa[part][name], sb[part][name]), (part, name)
    for part in ("actor_opt", "critic_opt"):
        assert torch.equal(sa[part]["m"], sb[part]["m"]) and torch.equal(sa[part]["v"],
                                                                         sb[part]["v"])


@needs_native
@pytest.mark.parametrize("kw", [{}, {"norm": "none"}, {"n_step": 3},
                                {"inverting_gradients": True},
                                {"noise": NoiseConfig(kind="gaussian")}],
                         ids=["layer-norm-ou", "no-norm", "n-step", "clipped", "gaussian"])
def test_background_updates_are_the_updates_bit_for_bit(kw: dict) -> None:
    inline, thread = make_agent(small_config(**kw)), make_agent(small_config(**kw))
    assert thread.can_update_in_background
    acts_i = _drive(inline, 300, background=False)
    acts_t = _drive(thread, 300, background=True)
    assert all(np.array_equal(x, y) for x, y in zip(acts_i, acts_t, strict=True))
    assert inline.updates == thread.updates == 300 - 40
    _same_state(inline, thread)
    # the last update's losses arrive when it is waited for
    thread.settle()
    assert thread.last_losses is not None and set(thread.last_losses) == {
        "critic_loss", "actor_loss", "q_mean"}


@needs_native
def test_reading_the_agent_waits_for_the_update(tmp_path: Path) -> None:
    """state_dict, save, snapshot and rollback taken while an update runs see it done."""
    ref, agent = make_agent(), make_agent()
    _drive(ref, 120, background=False)
    ref.update()
    _drive(agent, 120, background=True)
    assert agent.update(background=True) == {}  # in flight now
    _same_state(ref, agent)  # state_dict waited for it
    agent.update(background=True)
    agent.save(tmp_path / "a.pt")
    ref.update()
    _same_state(ref, DDPGAgent.load(tmp_path / "a.pt"))
    # a snapshot taken mid-update, then more background updates, then the rollback
    agent.update(background=True)
    snap = agent.snapshot(50)
    ref.update()
    before = ref.state_dict()
    _drive(agent, 30, background=True)
    agent.rollback(snap)
    after = agent.state_dict()
    for name, t in before["actor"].items():
        assert torch.equal(t, after["actor"][name])


def test_without_the_native_backend_background_is_the_ordinary_update() -> None:
    inline, other = make_agent(impl="autograd"), make_agent(impl="autograd")
    assert not other.can_update_in_background
    _drive(inline, 100, background=False)
    _drive(other, 100, background=True)
    for name, t in inline.actor.state_dict().items():
        assert torch.equal(t, other.actor.state_dict()[name])
    param = make_agent(small_config(noise=NoiseConfig(kind="param")))
    assert not param.can_update_in_background  # its adaptation needs the result at once
