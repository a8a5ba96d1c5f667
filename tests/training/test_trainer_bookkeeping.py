"""The trainer's bookkeeping: episodes, checkpoints, resume, stop, progress.

The simulator is not under test here, so a stand-in env (tests/training/standin_env.py)
drives; the same loop on real TORCS is tested in test_training_torcs.py. Small networks
keep it fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from standin_env import StandInTorcsEnv

from torcs_lab.common.config import RunConfig
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.trainer import DDPGTrainer


def _config(**over: object) -> RunConfig:
    base: dict[str, object] = {
        "tracks": ["g-track-1", "forza", "aalborg"], "steps": 500, "seed": 3,
        "episode": {"kind": "growing", "start": 80, "increment": 20},
        "reward": {"center": {"kind": "linear", "start": 1.0, "end": 0.0, "episodes": 4}},
        "checkpoint_every": 2,
        "agent": {"warmup_steps": 50, "buffer_size": 2000, "actor_hidden": [32, 32],
                  "critic_hidden": [32, 32]},
    }
    base.update(over)
    return RunConfig.model_validate(base)


def _trainer() -> DDPGTrainer:
    return DDPGTrainer(env_factory=lambda c: StandInTorcsEnv(c.tracks[0]))


def test_episodes_follow_the_schedules_and_checkpoints_are_written(tmp_path: Path) -> None:
    cfg = _config()
    ctx = LocalRunContext(checkpoint_dir=tmp_path, episodes_file=tmp_path / "eps.jsonl")
    _trainer().train(cfg, ctx)
    eps = ctx.episodes
    assert sum(e.length for e in eps) == cfg.steps
    # growing limit 80, 100, 120, ...: the stand-in never ends an episode itself here
    # (it drives straight), so every episode but the last runs to its limit
    assert [e.length for e in eps[:-1]] == [80 + 20 * k for k in range(len(eps) - 1)]
    assert {e.termination for e in eps[:-1]} <= {"time_limit", "turned"}
    assert eps[-1].termination in ("run_end", "turned", "time_limit")
    assert [e.global_step for e in eps] == [sum(x.length for x in eps[:k])
                                             for k in range(len(eps))]
    assert [e.reward_weights["center"] for e in eps[:5]] == pytest.approx(
        [1.0, 0.75, 0.5, 0.25, 0.0][:len(eps[:5])])
    assert {e.track for e in eps} <= set(cfg.tracks)
    assert len(eps) == len((tmp_path / "eps.jsonl").read_text().splitlines())
    for name in ("latest.pt", "latest.state.json", "best.pt", "best.state.json"):
        assert (tmp_path / name).is_file(), name
    state = ckpt.load_state(tmp_path)
    assert (state.episode, state.global_step, state.finished) == (len(eps), cfg.steps, True)
    assert state.config_hash == cfg.config_hash()
    assert ctx.last_progress["step"] == cfg.steps and ctx.last_progress["total"] == cfg.steps
    assert ctx.last_progress["episode"] == len(eps)


def test_a_schedule_per_step_follows_the_global_step(tmp_path: Path) -> None:
    marks = [[0, 1.0], [200, 0.5], [350, 0.25]]
    cfg = _config(reward={"center": {"kind": "stepwise", "steps": marks, "per": "step"}})
    ctx = LocalRunContext(checkpoint_dir=tmp_path, episodes_file=tmp_path / "eps.jsonl")
    _trainer().train(cfg, ctx)
    eps = ctx.episodes
    want = [1.0 if e.global_step < 200 else 0.5 if e.global_step < 350 else 0.25 for e in eps]
    assert [e.reward_weights["center"] for e in eps] == want
    assert set(want) == {1.0, 0.5, 0.25}  # episodes of 80, 100, 120, ... steps reach all three


def test_the_steer_cost_reads_the_agents_steer(tmp_path: Path) -> None:
    plain = LocalRunContext(checkpoint_dir=tmp_path / "plain")
    _trainer().train(_config(steps=300), plain)
    priced = LocalRunContext(checkpoint_dir=tmp_path / "priced")
    _trainer().train(_config(steps=300, reward={"steer": 1.0}), priced)
    assert {e.reward_weights.get("steer") for e in priced.episodes} == {1.0}
    assert "steer" not in plain.episodes[0].reward_weights
    # the first episode is the same drive up to its first update (warm-up: 50 steps), and
    # the exploring steer is never 0: its cost takes reward off every step of it
    assert priced.episodes[0].episode_return < plain.episodes[0].episode_return


TD3_AGENT = {"warmup_steps": 50, "buffer_size": 2000, "actor_hidden": [32, 32],
             "critic_hidden": [32, 32], "twin_critics": True, "policy_delay": 2,
             "target_noise": 0.2}


CRASH_REPLAY_AGENT = {"warmup_steps": 50, "buffer_size": 2000, "actor_hidden": [32, 32],
                      "critic_hidden": [32, 32],
                      "crash_replay": {"share": 0.25, "window": 10, "size": 100}}


LR_DECAY_AGENT = {"warmup_steps": 50, "buffer_size": 2000, "actor_hidden": [32, 32],
                  "critic_hidden": [32, 32], "lr_decay_to": 0.1}


@pytest.mark.parametrize("agent", ["ddpg", "td3", "noisy-sensors", "lr-decay", "mirrored",
                                   "random-start", "critic-norm", "speed-limit",
                                   "earned-speed-limit", "crash-replay"])
def test_stop_then_resume_continues_identically(tmp_path: Path, agent: str) -> None:
    cfg = {"ddpg": _config, "td3": lambda: _config(agent=TD3_AGENT),
           "noisy-sensors": lambda: _config(observation_noise=0.05),
           "lr-decay": lambda: _config(steps=2500, agent=LR_DECAY_AGENT),
           "mirrored": lambda: _config(mirror_replay=True),
           "random-start": lambda: _config(random_start=0.5),
           "critic-norm": lambda: _config(agent={**LR_DECAY_AGENT, "lr_decay_to": 1.0,
                                                 "critic_norm": "layer"}),
           "speed-limit": lambda: _config(speed_limit_kmh=SPEED_LIMIT),
           # blocks of 2 episodes: the stop after 3 leaves one open in the checkpoint
           "earned-speed-limit": lambda: _config(speed_limit_kmh=EARNED_LIMIT,
                                                 termination={"off_road": True}),
           # the stand-in's heading drifts past 3 degrees: episodes end turned
           "crash-replay": lambda: _config(agent=CRASH_REPLAY_AGENT,
                                           termination={"turned_deg": 3.0})}[agent]()
    whole = LocalRunContext(checkpoint_dir=tmp_path / "whole")
    _trainer().train(cfg, whole)

    part = tmp_path / "part"
    first = LocalRunContext(checkpoint_dir=part, stop_after_episodes=3)
    _trainer().train(cfg, first)
    assert len(first.episodes) == 3
    state = ckpt.load_state(part)
    assert state.episode == 3 and not state.finished
    assert state.global_step == sum(e.length for e in first.episodes)

    second = LocalRunContext(checkpoint_dir=part, resume=True)
    _trainer().train(cfg, second)
    assert second.resumed_at == (3, state.global_step)
    assert second.episodes[0].index == 3
    assert second.episodes[0].global_step == state.global_step
    both = first.episodes + second.episodes
    # same seed, checkpointed RNGs and replay: the resumed run is the uninterrupted one
    assert [(e.index, e.global_step, e.track, e.length) for e in both] == \
        [(e.index, e.global_step, e.track, e.length) for e in whole.episodes]
    assert [e.episode_return for e in both] == pytest.approx(
        [e.episode_return for e in whole.episodes], rel=1e-6)
    assert ckpt.load_state(part).speed_limit_kmh == ckpt.load_state(tmp_path / "whole") \
        .speed_limit_kmh
    assert [e.speed_limit_kmh for e in both] == [e.speed_limit_kmh for e in whole.episodes]
    if agent == "crash-replay":  # the resumed part drew on crashes kept before the stop
        assert "turned" in {e.termination for e in first.episodes}


SPEED_LIMIT = {"kind": "stepwise", "per": "step", "steps": [[0, 20.0], [200, 30.0], [350, 40.0]]}


class _LimitedStandIn(StandInTorcsEnv):
    """A stand-in with TorcsEnv's rev limiter; it notes the limit each reset drives under."""

    def __init__(self, track: str, made: list[_LimitedStandIn]) -> None:
        super().__init__(track)
        self.speed_limit_kmh: float | None = None
        self.limits: list[float | None] = []
        made.append(self)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self.limits.append(self.speed_limit_kmh)
        return super().reset(seed=seed, options=options)

    def step(self, action: object) -> tuple[dict, float, bool, bool, dict]:
        from torcs_lab.common.control import limited_accel

        steer, accel, brake = (float(a) for a in action)  # type: ignore[attr-defined]
        accel = limited_accel(accel, self.v * 3.6, self.speed_limit_kmh)
        return super().step([steer, accel, brake])


def test_a_speed_limit_is_set_per_episode_and_evaluated_under(tmp_path: Path) -> None:
    """Each training episode drives under the schedule's limit at its start; a periodic
    evaluation and the checkpoint keep the limit of the last training episode."""
    from torcs_lab.agent import DDPGAgent

    made: list[_LimitedStandIn] = []
    cfg = _config(speed_limit_kmh=SPEED_LIMIT, eval_every=200, eval_tracks=["g-track-2"])
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    DDPGTrainer(env_factory=lambda c: _LimitedStandIn(c.tracks[0], made)).train(cfg, ctx)
    eps = ctx.episodes
    want = [20.0 if e.global_step < 200 else 30.0 if e.global_step < 350 else 40.0
            for e in eps]
    train, evals = made[0], made[1:]
    assert train.limits == want and set(want) == {20.0, 30.0, 40.0}
    # each evaluation (after the episode that crosses a mark of 200 steps, and at the end)
    # drives under the limit of that episode, which started before the mark: here 20 at
    # step 300 (the schedule says 30 there), 30 at 440, 40 at the end
    steps = sorted({e.step for e in ctx.evaluations})
    assert len(evals) == len(steps) >= 2
    last = [[e for e in eps if e.global_step < s][-1] for s in steps]
    assert [ev.limits for ev in evals] == [[cfg.speed_limit_at(e.index, e.global_step)]
                                           for e in last]
    assert [ev.limits[0] for ev in evals] != [cfg.speed_limit_at(0, s) for s in steps]
    state = ckpt.load_state(tmp_path)
    assert state.speed_limit_kmh == want[-1] == 40.0
    assert DDPGAgent.load(ckpt.agent_path(tmp_path, ckpt.LATEST)).meta["speed_limit_kmh"] == 40.0


EARNED_LIMIT = {"kind": "earned", "start": 20.0, "max": 35.0, "step_kmh": 5.0, "episodes": 2,
                "raise_below": 0.5, "lower_above": 0.6, "min_speed_share": 0.0}


def test_an_earned_speed_limit_follows_the_episodes_it_judges(tmp_path: Path) -> None:
    """Each block of 2 training episodes is judged by the rule; the next episodes drive
    under its verdict, each episode's record keeps its limit, the checkpoint the last."""
    from torcs_lab.common.config import EarnedSpeedLimit
    from torcs_lab.training.speed_limit import CRASHES

    made: list[_LimitedStandIn] = []
    cfg = _config(steps=900, speed_limit_kmh=EARNED_LIMIT, termination={"off_road": True})
    rule = cfg.speed_limit_kmh
    assert isinstance(rule, EarnedSpeedLimit)
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    DDPGTrainer(env_factory=lambda c: _LimitedStandIn(c.tracks[0], made)).train(cfg, ctx)
    eps = ctx.episodes
    want, limit = [], 20.0
    for i in range(len(eps)):
        want.append(limit)
        if i % 2 == 1:
            block = eps[i - 1: i + 1]
            limit = rule.judge(limit, sum(b.termination in CRASHES for b in block), 2,
                               sum(b.mean_speed_kmh for b in block) / 2)
    assert [e.speed_limit_kmh for e in eps] == want == made[0].limits
    assert len(set(want)) > 1  # it was judged, and moved
    state = ckpt.load_state(tmp_path)
    assert state.speed_limit_kmh == limit
    assert state.limit_block_episodes == len(eps) % 2


def test_observation_noise_reaches_what_the_agent_sees_and_stores(tmp_path: Path) -> None:
    import torch

    replays = {}
    for sd in (0.0, 0.05):
        cfg = _config(steps=120, observation_noise=sd)
        _trainer().train(cfg, LocalRunContext(checkpoint_dir=tmp_path / str(sd)))
        replays[sd] = torch.load(tmp_path / str(sd) / "latest.pt",
                                 weights_only=False)["replay"]
    clean, noisy = replays[0.0], replays[0.05]
    # the first row's observation is the reset's, whatever the agent did: only the noise
    # tells the two runs' rows apart there
    diff = (noisy["obs"][0] - clean["obs"][0]).numpy()
    assert 0.02 < float(diff.std()) < 0.1 and abs(float(diff.mean())) < 0.03
    # each stored next observation is the next row's observation: one draw per reading
    n = int(noisy["size"])
    assert torch.equal(noisy["next_obs"][: n - 2][:5], noisy["obs"][1:6])
    assert _config(observation_noise=0.05).config_hash() != _config().config_hash()
    with pytest.raises(ValueError, match="observation_noise"):
        _config(observation_noise=-0.1)


def test_a_mirrored_replay_holds_each_step_twice(tmp_path: Path) -> None:
    import torch

    _trainer().train(_config(steps=120, mirror_replay=True),
                     LocalRunContext(checkpoint_dir=tmp_path))
    replay = torch.load(tmp_path / "latest.pt", weights_only=False)["replay"]
    assert int(replay["size"]) == 240
    obs = replay["obs"]
    # angle, trackPos, speedY change sign; the range finders and wheels swap sides
    torch.testing.assert_close(obs[1::2, 0], -obs[0::2, 0])
    torch.testing.assert_close(obs[1::2, 1:20], obs[0::2, 1:20].flip(1))
    torch.testing.assert_close(obs[1::2, 20], -obs[0::2, 20])
    torch.testing.assert_close(replay["action"][1::2, 0], -replay["action"][0::2, 0])


def test_the_learning_rates_fall_with_the_runs_steps(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from torcs_lab.agent.ddpg import DDPGAgent
    from torcs_lab.training.parts import LR_SCALE_EVERY, lr_scale

    cfg = _config(steps=2500, agent=LR_DECAY_AGENT)
    assert [lr_scale(cfg, s) for s in (0, 999, 1000, 2499, 2500, 9000)] == pytest.approx(
        [1.0, 1.0, 0.64, 0.28, 0.28, 0.1])
    assert lr_scale(_config(), 400) == 1.0 and LR_SCALE_EVERY == 1000
    seen: list[float] = []
    real = DDPGAgent.set_lr_scale
    monkeypatch.setattr(DDPGAgent, "set_lr_scale",
                        lambda self, f: (seen.append(f), real(self, f))[1])
    _trainer().train(cfg, LocalRunContext(checkpoint_dir=tmp_path))
    # every episode starts at its step's value, and each 1,000-step mark moves it on
    assert sorted(set(seen), reverse=True) == pytest.approx([1.0, 0.64, 0.28])
    assert seen == sorted(seen, reverse=True)
    seen.clear()
    _trainer().train(_config(steps=300), LocalRunContext(checkpoint_dir=tmp_path / "const"))
    assert seen == []  # constant learning rates (the default): never called


def test_resume_with_another_config_is_refused(tmp_path: Path) -> None:
    _trainer().train(_config(steps=200), LocalRunContext(checkpoint_dir=tmp_path,
                                                          stop_after_episodes=1))
    other = _config(steps=200, seed=4)
    with pytest.raises(ValueError, match="cannot resume"):
        _trainer().train(other, LocalRunContext(checkpoint_dir=tmp_path, resume=True))


def test_resume_without_checkpoint_starts_over(tmp_path: Path) -> None:
    ctx = LocalRunContext(checkpoint_dir=tmp_path / "new", resume=True)
    _trainer().train(_config(steps=150), ctx)
    assert ctx.resumed_at == (0, 0)
    assert ctx.episodes[0].index == 0 and ctx.episodes[0].global_step == 0
    assert json.loads((tmp_path / "new" / "latest.state.json").read_text())["global_step"] == 150


def test_no_progress_terminates(tmp_path: Path) -> None:
    cfg = _config(steps=100, termination={"no_progress_steps": 30, "no_progress_m": 1.0},
                  episode={"kind": "constant", "max_steps": 1000})
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    DDPGTrainer(env_factory=lambda c: StandInTorcsEnv(stuck=True)).train(cfg, ctx)
    # the rule needs 30 steps of history: it fires at step 31 of each episode
    assert [(e.length, e.termination) for e in ctx.episodes] == \
        [(31, "no_progress")] * 3 + [(7, "run_end")]


class _CrashingStandIn(StandInTorcsEnv):
    """The stand-in, but torcs-bin "dies" at step 20 of the listed episodes (0-based)."""

    def __init__(self, crash_episodes: set[int]) -> None:
        super().__init__()
        self.crash_episodes = crash_episodes
        self.episode = -1

    def reset(self, seed=None, options=None):  # noqa: ANN001, ANN201
        self.episode += 1
        return super().reset(seed=seed, options=options)

    def step(self, action):  # noqa: ANN001, ANN201
        from torcs_lab.torcs.errors import TorcsCrashed

        if self.episode in self.crash_episodes and self.steps == 20:
            raise TorcsCrashed("stand-in crash")
        return super().step(action)


def test_a_simulator_crash_costs_one_episode(tmp_path: Path) -> None:
    cfg = _config(steps=300, episode={"kind": "constant", "max_steps": 100})
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    DDPGTrainer(env_factory=lambda c: _CrashingStandIn({1})).train(cfg, ctx)
    assert [(e.length, e.termination) for e in ctx.episodes][:3] == [
        (100, "time_limit"), (20, "env_error"), (100, "time_limit")]
    assert sum(e.length for e in ctx.episodes) == 300


def test_repeated_crashes_fail_the_run(tmp_path: Path) -> None:
    cfg = _config(steps=1000, episode={"kind": "constant", "max_steps": 100})
    with pytest.raises(RuntimeError, match="3 consecutive episodes"):
        DDPGTrainer(env_factory=lambda c: _CrashingStandIn({1, 2, 3})).train(
            cfg, LocalRunContext(checkpoint_dir=tmp_path))


class _KilledAfter(LocalRunContext):
    """A context whose process 'dies' (an exception nothing catches) after N episodes."""

    def __init__(self, episodes: int, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.die_after = episodes

    def record_episode(self, episode: object) -> None:
        super().record_episode(episode)  # type: ignore[arg-type]
        if len(self.episodes) >= self.die_after:
            raise SystemExit("killed")


def test_a_kill_between_episode_checkpoints_loses_at_most_the_time_interval(
        tmp_path: Path) -> None:
    # checkpoint_every 1000 episodes: only the wall-clock checkpoint (every episode here,
    # checkpoint_every_s=0) can keep the work of a run killed at its 4th episode
    cfg = _config(checkpoint_every=1000)
    whole = LocalRunContext(checkpoint_dir=tmp_path / "whole")
    DDPGTrainer(env_factory=lambda c: StandInTorcsEnv(c.tracks[0]),
                checkpoint_every_s=None).train(cfg, whole)

    part = tmp_path / "part"
    killed = _KilledAfter(4, checkpoint_dir=part)
    with pytest.raises(SystemExit):
        DDPGTrainer(env_factory=lambda c: StandInTorcsEnv(c.tracks[0]),
                    checkpoint_every_s=0.0).train(cfg, killed)
    state = ckpt.load_state(part)
    assert state.episode == 3  # the 4th episode's checkpoint came after the kill
    assert not (part / "best.pt").exists()  # the clock never chooses the best agent

    resumed = LocalRunContext(checkpoint_dir=part, resume=True)
    _trainer().train(cfg, resumed)
    assert resumed.resumed_at == (3, state.global_step)
    both = killed.episodes[:3] + resumed.episodes
    assert [(e.index, e.global_step, e.track, e.length) for e in both] == \
        [(e.index, e.global_step, e.track, e.length) for e in whole.episodes]
    assert [e.episode_return for e in both] == pytest.approx(
        [e.episode_return for e in whole.episodes], rel=1e-6)


def test_a_random_start_episode_keeps_only_the_agents_steps(tmp_path: Path) -> None:
    """With ``random_start`` the scripted lead-in's steps are simulator time only: the
    budget, the episodes' lengths and the replay hold the agent's steps."""
    trainer = _trainer()
    ctx = LocalRunContext(checkpoint_dir=tmp_path)
    cfg = _config(steps=300, random_start=1.0)
    trainer.train(cfg, ctx)
    assert sum(e.length for e in ctx.episodes) == 300
    assert trainer.last_stats.lead_in_steps > 0
    # each episode's record says how many steps its lead-in drove (the database keeps it)
    assert sum(e.lead_in_steps for e in ctx.episodes) == trainer.last_stats.lead_in_steps
    import torch

    replay = torch.load(tmp_path / "latest.pt", weights_only=False)["replay"]
    assert int(replay["size"]) == 300
