"""Checkpoint files broken on purpose, without the simulator (the trainer drives the
stand-in env of tests/training; TORCS is not what these tests are about): a crash in the
middle of a write, truncated and overwritten files, a file that would run code, another
run's checkpoint, no checkpoint at all."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "training"))

from standin_env import StandInTorcsEnv  # noqa: E402

from torcs_lab.agent.ddpg import DDPGAgent  # noqa: E402
from torcs_lab.agent.files import AgentFileError  # noqa: E402
from torcs_lab.common.config import RunConfig  # noqa: E402
from torcs_lab.training import checkpoints as ckpt  # noqa: E402
from torcs_lab.training.context import LocalRunContext  # noqa: E402
from torcs_lab.training.evaluate import run_checkpoint, verify_checkpoint  # noqa: E402
from torcs_lab.training.trainer import DDPGTrainer  # noqa: E402

pytestmark = pytest.mark.faults


@dataclass
class _RunCtx(LocalRunContext):
    """The standalone context plus the run's uid, as the runner's context has it."""

    run_uid: str = ""


def _config(**over: object) -> RunConfig:
    base: dict[str, object] = {
        "tracks": ["g-track-1", "forza"], "steps": 400, "seed": 5,
        "episode": {"kind": "constant", "max_steps": 60}, "checkpoint_every": 2,
        "agent": {"warmup_steps": 30, "buffer_size": 1000, "actor_hidden": [16, 16],
                  "critic_hidden": [16, 16]},
    }
    base.update(over)
    return RunConfig.model_validate(base)


def _train(ctx: LocalRunContext, cfg: RunConfig | None = None) -> None:
    DDPGTrainer(env_factory=lambda c: StandInTorcsEnv(c.tracks[0])).train(cfg or _config(), ctx)


def _key(ctx: LocalRunContext) -> list[tuple]:
    return [(e.index, e.global_step, e.track, e.length, e.episode_return) for e in ctx.episodes]


def test_a_crash_in_the_middle_of_a_write_leaves_a_complete_checkpoint(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _config()
    _train(LocalRunContext(checkpoint_dir=tmp_path, stop_after_episodes=2), cfg)
    state = ckpt.load_state(tmp_path)
    assert state.agent_sha256 == ckpt.sha256_file(tmp_path / "latest.pt")
    agent, _ = ckpt.read_checkpoint(tmp_path, ckpt.LATEST, config_hash=cfg.config_hash())

    real = os.replace

    def crash(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst).name == "latest.pt":  # after `latest` became `previous`: the power goes
            raise OSError("simulated crash")
        real(src, dst)

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        ckpt.write_checkpoint(tmp_path, ckpt.LATEST, agent, state, include_replay=True,
                              keep_previous=True)
    monkeypatch.setattr(os, "replace", real)
    with pytest.raises(ckpt.CheckpointMissing):
        ckpt.read_checkpoint(tmp_path, ckpt.LATEST)
    _, prev = ckpt.read_checkpoint(tmp_path, ckpt.PREVIOUS, config_hash=cfg.config_hash())
    assert prev.episode == 2
    # and a resume takes it, with a warning
    with pytest.warns(RuntimeWarning, match="resuming from the previous checkpoint"):
        _train(ctx := LocalRunContext(checkpoint_dir=tmp_path, resume=True), cfg)
    assert ctx.resumed_at == (2, prev.global_step)


@pytest.mark.parametrize("how", ["truncated", "random-bytes", "empty", "state-garbage"])
def test_a_damaged_checkpoint_is_one_line_naming_the_file(tmp_path: Path, how: str) -> None:
    cfg = _config()
    _train(LocalRunContext(checkpoint_dir=tmp_path, stop_after_episodes=4), cfg)
    pt = tmp_path / "latest.pt"
    size = pt.stat().st_size
    if how == "truncated":
        os.truncate(pt, size // 3)
    elif how == "random-bytes":
        pt.write_bytes(os.urandom(size))
    elif how == "empty":
        pt.write_bytes(b"")
    else:
        (tmp_path / "latest.state.json").write_text('{"episode": 4, "glob')
    with pytest.raises(ckpt.CheckpointDamaged) as e:
        run_checkpoint(tmp_path, "latest", run_uid=None, config_hash=cfg.config_hash())
    msg = str(e.value)
    assert "\n" not in msg and "damaged" in msg and "weights_only" not in msg
    assert str(tmp_path / "latest") in msg and "--checkpoint best" in msg
    # the agent file alone (no state beside it): torch's failure, in one line too
    if how in ("truncated", "random-bytes", "empty"):
        (tmp_path / "latest.state.json").unlink()
        with pytest.raises(ckpt.CheckpointDamaged) as e:
            verify_checkpoint(pt, run_uid=None, config_hash=None)
        assert "\n" not in str(e.value) and str(pt) in str(e.value)
        assert "weights_only" not in str(e.value)


class _Payload:
    """Unpickling this would run code (what a file from elsewhere may hold)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.touch, (self.marker,))


def test_agent_files_are_read_without_running_code(tmp_path: Path) -> None:
    import torch

    marker = tmp_path / "code-ran"
    evil = tmp_path / "evil.pt"
    torch.save({"format": 1, "payload": _Payload(marker)}, evil)
    with pytest.raises(AgentFileError) as e:
        DDPGAgent.load(evil)
    assert not marker.exists()
    assert "\n" not in str(e.value) and "weights_only" not in str(e.value)


def test_another_runs_checkpoint_is_refused_by_resume_and_evaluate(tmp_path: Path) -> None:
    cfg = _config()
    _train(_RunCtx(checkpoint_dir=tmp_path, stop_after_episodes=2, run_uid="a" * 32), cfg)
    state = json.loads((tmp_path / "latest.state.json").read_text())
    assert state["run_uid"] == "a" * 32
    with pytest.raises(ckpt.CheckpointMismatch, match="belongs to another run"):
        _train(_RunCtx(checkpoint_dir=tmp_path, resume=True, run_uid="b" * 32), cfg)
    with pytest.raises(ckpt.CheckpointMismatch, match="belongs to another run"):
        run_checkpoint(tmp_path, "latest", run_uid="b" * 32, config_hash=cfg.config_hash())
    with pytest.raises(ckpt.CheckpointMismatch, match="written with config"):
        run_checkpoint(tmp_path, "best", run_uid="a" * 32,
                       config_hash=_config(seed=6).config_hash())
    # the agent file on its own (its state file gone): the identity inside it still tells
    (tmp_path / "latest.state.json").unlink()
    with pytest.raises(ckpt.CheckpointMismatch, match="belongs to another run"):
        verify_checkpoint(tmp_path / "latest.pt", run_uid="b" * 32, config_hash=None)
    assert verify_checkpoint(tmp_path / "latest.pt", run_uid="a" * 32,
                             config_hash=cfg.config_hash()) is not None


def test_resume_without_a_checkpoint_warns_then_starts_over(tmp_path: Path) -> None:
    with pytest.warns(RuntimeWarning, match="no checkpoint to resume from"):
        _train(ctx := LocalRunContext(checkpoint_dir=tmp_path / "none", resume=True))
    assert ctx.resumed_at == (0, 0) and ctx.episodes[0].index == 0


def test_only_damaged_checkpoints_left_fails_the_resume_in_one_line(tmp_path: Path) -> None:
    _train(LocalRunContext(checkpoint_dir=tmp_path, stop_after_episodes=4))
    for name in ("latest.pt", "previous.pt"):
        (tmp_path / name).write_bytes(b"garbage")
    with pytest.raises(ckpt.CheckpointDamaged) as e:
        _train(LocalRunContext(checkpoint_dir=tmp_path, resume=True))
    assert "\n" not in str(e.value) and "without --resume" in str(e.value)
    assert (tmp_path / "latest.state.json").exists()  # nothing deleted


def test_a_stop_mid_episode_then_resume_equals_no_stop(tmp_path: Path) -> None:
    """The stand-in's version of the fault suite's real-TORCS check: the stop lands in the
    middle of an episode (every 50 steps the trainer polls; episodes are 60 long)."""
    cfg = _config(episode={"kind": "constant", "max_steps": 120})
    whole = LocalRunContext(checkpoint_dir=tmp_path / "whole")
    _train(whole, cfg)

    @dataclass
    class _StopAtPoll(LocalRunContext):
        # the trainer polls at steps 50 and 100 of an episode and at its end: the 7th
        # poll is step 50 of the third episode
        polls: int = 0

        def should_stop(self) -> bool:
            self.polls += 1
            return self.polls >= 7

    part = _StopAtPoll(checkpoint_dir=tmp_path / "part")
    _train(part, cfg)
    assert [e.length for e in part.episodes] == [120, 120]  # the partial third one: gone
    assert part.last_progress["step"] == 240  # and its steps given back
    state = ckpt.load_state(tmp_path / "part")
    assert state.episode == len(part.episodes)
    rest = LocalRunContext(checkpoint_dir=tmp_path / "part", resume=True)
    _train(rest, cfg)
    assert _key(part) + _key(rest) == _key(whole)
    best_whole = ckpt.load_state(tmp_path / "whole", ckpt.BEST)
    best_part = ckpt.load_state(tmp_path / "part", ckpt.BEST)
    assert (best_part.episode, best_part.best_smoothed_return) == \
        (best_whole.episode, best_whole.best_smoothed_return)


def test_a_resumed_agent_keeps_the_update_backend_it_was_trained_with(tmp_path: Path) -> None:
    """native and python round differently: a resume must not switch between them
    (a plain load takes the machine's backend; tests/agent/test_native_update.py)."""
    import numpy as np

    from torcs_lab.common.config import AgentConfig

    cfg = AgentConfig.model_validate({"actor_hidden": [8, 8], "critic_hidden": [8, 8],
                                      "buffer_size": 100})
    low = np.array([-1.0, 0.0, 0.0], np.float32)
    high = np.array([1.0, 1.0, 1.0], np.float32)
    agent = DDPGAgent(5, low, high, cfg, update_impl="python")
    assert agent.update_backend == "python"
    agent.save(tmp_path / "a.pt")
    assert DDPGAgent.load(tmp_path / "a.pt").meta["saved_update_backend"] == "python"
    from torcs_lab.training.parts import resume_agent

    again = resume_agent(tmp_path / "a.pt", "cpu")
    assert again.update_backend == "python"  # even where the native update is built
