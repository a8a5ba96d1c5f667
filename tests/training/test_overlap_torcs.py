"""The trainer's overlap on the real TORCS: the gradient update runs while the simulator
computes the step (``TorcsEnv.send_action`` ... ``receive``).

The overlap changes nothing but timing: a run through an env whose ``send_action`` only
stores the action and whose ``receive`` then calls ``step`` (the same calls in the same
order, nothing concurrent) gives bitwise the same episodes and networks, and so does a run
whose updates (and actor forward passes) run on the native backend's own thread while the
loop sends the action, reads the answer and stores the transition (``update_thread``).
Each update then sees the transitions up to the previous step; in lockstep (an env with
``step`` only) it sees the current one, so there is one update more.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from torcs_lab.common.config import RunConfig
from torcs_lab.training import trainer as trainer_module
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.parts import make_env
from torcs_lab.training.trainer import DDPGTrainer

pytestmark = pytest.mark.torcs

STEPS, WARMUP = 360, 120
REAL_MAKE_AGENT = trainer_module.make_agent


class Sequential:
    """TorcsEnv's split step without the concurrency: ``receive`` does the whole step."""

    def __init__(self, env: Any) -> None:
        self.env, self._action = env, None

    def reset(self, **kw: Any) -> Any:
        return self.env.reset(**kw)

    def send_action(self, action: Any) -> None:
        self._action = action

    def receive(self) -> Any:
        action, self._action = self._action, None
        return self.env.step(action)

    def close(self) -> None:
        self.env.close()


class Lockstep:
    """TorcsEnv with ``step`` only: the trainer cannot overlap."""

    def __init__(self, env: Any) -> None:
        self.env = env

    def reset(self, **kw: Any) -> Any:
        return self.env.reset(**kw)

    def step(self, action: Any) -> Any:
        return self.env.step(action)

    def close(self) -> None:
        self.env.close()


def _train(tmp_path: Path, name: str, wrap: Any, monkeypatch: pytest.MonkeyPatch,
           update_thread: bool = False
           ) -> tuple[LocalRunContext, Any, list[tuple[int, int, bool, bool]]]:
    """One short run; returns its context, agent and per update call (steps observed,
    replay rows, whether an action was out at the simulator, whether in the background)."""
    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": STEPS, "seed": 3,
        "episode": {"kind": "constant", "max_steps": 150},
        "agent": {"warmup_steps": WARMUP, "buffer_size": 2000, "batch_size": 16,
                  "actor_hidden": [64, 48], "critic_hidden": [64, 48]},
        "checkpoint_every": 100,
    })
    envs: list[Any] = []
    calls: list[tuple[int, int, bool, bool]] = []
    agents: list[Any] = []

    def make_agent(config: RunConfig, obs_dim: int, device: str) -> Any:
        agent = REAL_MAKE_AGENT(config, obs_dim, device)
        update = agent.update

        def spy(background: bool = False) -> Any:
            torcs = getattr(envs[-1], "env", envs[-1])
            calls.append((agent.total_steps, len(agent.buffer), bool(torcs._sent), background))
            return update(background=background)

        agent.update = spy
        agents.append(agent)
        return agent

    def factory(config: RunConfig) -> Any:
        envs.append(wrap(make_env(config)))
        return envs[-1]

    monkeypatch.setattr(trainer_module, "make_agent", make_agent)
    ctx = LocalRunContext(checkpoint_dir=tmp_path / name)
    DDPGTrainer(device="cpu", env_factory=factory, update_thread=update_thread).train(cfg, ctx)
    return ctx, agents[0], calls


def _flat(state: Any) -> torch.Tensor:
    """Every tensor of a (nested) state dict, in order, as one vector."""
    if isinstance(state, torch.Tensor):
        return state.reshape(-1).float()
    if isinstance(state, dict):
        parts = [_flat(v) for v in state.values()]
    elif isinstance(state, (list, tuple)):
        parts = [_flat(v) for v in state]
    else:
        parts = [torch.tensor([float(state)])] if isinstance(state, (int, float)) else []
    return torch.cat(parts) if parts else torch.zeros(0)


def _episodes(ctx: LocalRunContext) -> list[tuple[Any, ...]]:
    return [(e.index, e.length, e.episode_return, e.distance_m, e.termination)
            for e in ctx.episodes]


def test_overlap_is_the_sequential_run_bit_for_bit(torcs_robot: None, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    ctx_o, agent_o, calls_o = _train(tmp_path, "overlap", lambda e: e, monkeypatch)
    ctx_t, agent_t, calls_t = _train(tmp_path, "thread", lambda e: e, monkeypatch,
                                     update_thread=True)
    ctx_s, agent_s, calls_s = _train(tmp_path, "sequential", Sequential, monkeypatch)
    ctx_l, agent_l, calls_l = _train(tmp_path, "lockstep", Lockstep, monkeypatch)

    # one update call per env step; while overlapped, TORCS had the action (it was
    # simulating), and the update saw every transition but the one being simulated
    assert len(calls_o) == len(calls_t) == len(calls_s) == len(calls_l) == STEPS
    assert all(sent and not bg for _, _, sent, bg in calls_o)
    assert not any(sent or bg for _, _, sent, bg in calls_s + calls_l)
    # the update thread: started just before the action goes out (the thread runs it
    # while this one sends, waits and stores), from the first update on
    assert agent_t.can_update_in_background
    assert all(bg and not sent for _, _, sent, bg in calls_t)
    for calls in (calls_o, calls_t):
        assert [(t, rows) for t, rows, _, _ in calls] == [(i, i) for i in range(STEPS)]
    assert [(t, rows) for t, rows, _, _ in calls_l] == [(i + 1, i + 1) for i in range(STEPS)]
    assert agent_o.updates == agent_t.updates == STEPS - WARMUP
    assert agent_l.updates == STEPS - WARMUP + 1

    # neither the overlap nor the thread changes anything: same episodes, same networks
    # and optimiser moments, bit for bit
    assert len(ctx_o.episodes) >= 2
    assert _episodes(ctx_o) == _episodes(ctx_s) == _episodes(ctx_t)
    for other in (agent_s, agent_t):
        for part in ("actor", "critic", "actor_target", "critic_target", "actor_opt",
                     "critic_opt"):
            a, b = agent_o.state_dict()[part], other.state_dict()[part]
            assert torch.equal(_flat(a), _flat(b)), part
    # lockstep learns from one transition more at every update: a different run
    assert _episodes(ctx_l) != _episodes(ctx_o)
