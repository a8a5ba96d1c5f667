"""Periodic evaluation during training (``eval_every``), on the real TORCS.

The evaluation must not change the training: a run with it records bit for bit the same
episodes as the same run without it, plus evaluations at every mark and at the end.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from torcs_lab.common.config import RunConfig
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.periodic import PeriodicEvaluator, evaluation_tracks
from torcs_lab.training.trainer import DDPGTrainer

pytestmark = pytest.mark.torcs


def _config(**kw: object) -> RunConfig:
    return RunConfig.model_validate({
        "tracks": ["g-track-1"], "eval_tracks": ["g-track-2"], "steps": 450, "seed": 3,
        "episode": {"max_steps": 100}, "checkpoint_every": 100,
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000,
                  "actor_hidden": [32, 32], "critic_hidden": [32, 32]}, **kw})


def _train(cfg: RunConfig, tmp: Path) -> LocalRunContext:
    ctx = LocalRunContext(checkpoint_dir=tmp)
    DDPGTrainer(device="cpu").train(cfg, ctx)
    return ctx


def test_evaluations_at_each_mark_and_training_unchanged(torcs_robot: None,
                                                         tmp_path: Path) -> None:
    plain = _train(_config(), tmp_path / "plain")
    with_eval = _train(_config(eval_every=200, eval_train_tracks=True), tmp_path / "eval")
    assert plain.evaluations == []
    # episodes of 100 steps: the marks 200 and 400 fall on episode ends; 450 is the end
    steps = sorted({e.step for e in with_eval.evaluations})
    assert steps == [200, 400, 450]
    for step in steps:
        assert sorted(e.track for e in with_eval.evaluations if e.step == step) == \
            ["g-track-1", "g-track-2"]
    assert all(e.checkpoint == f"step {e.step}" and e.distance_before_offroad_m >= 0
               for e in with_eval.evaluations)
    assert [(e.index, e.track, e.length, e.episode_return) for e in with_eval.episodes] == \
        [(e.index, e.track, e.length, e.episode_return) for e in plain.episodes]
    # eval-best: the agent at the first mark with the best score on the training track
    # (g-track-1; the held-out g-track-2 never chooses)
    from torcs_lab.common.summaries import evaluation_score
    from torcs_lab.training import checkpoints as ckpt

    scores = {step: evaluation_score([e.laps], [e.distance_before_offroad_m])
              for step in steps for e in with_eval.evaluations
              if e.step == step and e.track == "g-track-1"}
    best_step = max(steps, key=lambda st: (scores[st], -st))
    state = ckpt.load_state(tmp_path / "eval", ckpt.EVAL_BEST)
    assert state.global_step == best_step
    assert tuple(state.best_eval_score) == pytest.approx(scores[best_step])
    assert ckpt.load_state(tmp_path / "eval", ckpt.LATEST).best_eval_score == \
        state.best_eval_score
    assert not ckpt.agent_path(tmp_path / "plain", ckpt.EVAL_BEST).exists()
    assert ckpt.resolve_checkpoint(tmp_path / "eval", "eval-best").name == "eval-best.pt"
    # every mark's driver is kept as an agent file, the eval-best one among them: the
    # same actor as the eval-best checkpoint's, loadable without the run
    import torch

    from torcs_lab.agent import DDPGAgent
    from torcs_lab.training.agent_file import load_driver

    kept = sorted((tmp_path / "eval" / ckpt.EVAL_AGENTS).iterdir())
    assert [p.name for p in kept] == [f"step-{st}.agent.pt" for st in steps]
    driver = load_driver(ckpt.eval_agent_path(tmp_path / "eval", best_step))
    assert f"periodic evaluation at step {best_step}" in driver.meta.source
    best = DDPGAgent.load(ckpt.agent_path(tmp_path / "eval", ckpt.EVAL_BEST), "cpu")
    for (k, v), (k2, v2) in zip(driver.actor.state_dict().items(),
                                best.policy.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2)
    assert not (tmp_path / "plain" / ckpt.EVAL_AGENTS).exists()


def test_schedule_of_marks_and_tracks() -> None:
    cfg = _config(eval_every=1000, eval_tracks=["forza", "g-track-1"], eval_train_tracks=True)
    assert evaluation_tracks(cfg) == ["forza", "g-track-1"]  # each track once
    ev = PeriodicEvaluator(cfg, env_factory=lambda c: None)
    ev.start(0)
    assert not ev.due(999) and ev.due(1000) and ev.due(1500)
    ev.start(2500)  # a resumed run: the next mark after its checkpoint
    assert not ev.due(2999) and ev.due(3000)
    off = PeriodicEvaluator(_config(), env_factory=lambda c: None)
    off.start(0)
    assert not off.enabled and not off.due(10**9)


def test_added_knobs_keep_old_config_hashes() -> None:
    """Runs recorded before eval_every existed keep their identity (the hash leaves
    later-added knobs out while they have their default)."""
    cfg = _config()
    assert "eval_every" not in cfg.identity() and "eval_every" in cfg.model_dump()
    assert _config(eval_every=5).config_hash() != cfg.config_hash()
    assert RunConfig().config_hash() == "e403640b9c278b81"  # the hash before eval_every
