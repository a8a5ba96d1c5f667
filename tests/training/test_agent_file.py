"""Agent files (the actor and how it observes, in one small file) and driving them on
the real TORCS without a database."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torcs_lab.common.config import RunConfig
from torcs_lab.common.control import steer_scale
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.agent_file import AgentFileError, drive_agent, export_agent, load_driver
from torcs_lab.training.context import LocalRunContext
from torcs_lab.training.evaluate import evaluate_checkpoint
from torcs_lab.training.parts import make_observation_builder
from torcs_lab.training.trainer import DDPGTrainer

pytestmark = pytest.mark.torcs


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunConfig, Path]:
    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": 300, "seed": 1, "sensors": {"mask": "odd"},
        "episode": {"max_steps": 150},
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000}})
    d = tmp_path_factory.mktemp("run")
    DDPGTrainer(device="cpu").train(cfg, LocalRunContext(checkpoint_dir=d))
    return cfg, ckpt.agent_path(d, ckpt.LATEST)


def test_export_is_small_and_drives_like_the_checkpoint(torcs_robot: None, trained,  # type: ignore[no-untyped-def]
                                                        tmp_path: Path) -> None:
    from torcs_lab.agent import DDPGAgent

    cfg, checkpoint = trained
    out = export_agent(checkpoint, cfg, tmp_path / "odd.agent.pt", source="test run")
    assert out.stat().st_size < checkpoint.stat().st_size / 2
    assert out.stat().st_size < 3_000_000  # the paper's actor: ~130k weights
    driver = load_driver(out)
    assert driver.meta.sensors["mask"] == "odd" and driver.builder.dim == 15
    agent = DDPGAgent.load(checkpoint)
    x = np.random.default_rng(0).standard_normal(15).astype(np.float32)
    # the same weights through the same torch forward, to the bit (the native backend's
    # forward rounds differently: a lap driven by either diverges within seconds)
    low, high = agent.action_low, agent.action_high
    np.testing.assert_array_equal(np.clip(driver.act(x), low, high), agent.act(x, explore=False))
    # a checkpoint drives too when the run's config says how it observes
    assert load_driver(checkpoint, cfg).builder.dim == make_observation_builder(cfg).dim
    report = drive_agent(driver, "g-track-2", 1, builtin=("berniw", 53.4))
    assert report.track == "g-track-2" and report.distance_m >= 0 and report.agent == "test run"
    # and the drive repeats the evaluation the trainer makes of the same checkpoint
    (evaluation,) = evaluate_checkpoint(cfg, checkpoint, ["g-track-2"], 1)
    assert (evaluation.record.distance_before_offroad_m, evaluation.end) == \
        (report.distance_m, report.end)
    assert report.builtin_ratio is None or report.builtin_ratio > 0
    assert report.end in ("laps_done", "off_road", "turned", "stalled", "time_cap", "race_end")


def test_unreadable_files_say_why(trained, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, checkpoint = trained
    with pytest.raises(AgentFileError, match="run checkpoint"):
        load_driver(checkpoint)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a torch file")
    with pytest.raises(AgentFileError, match="not readable"):
        load_driver(bad)
    with pytest.raises(AgentFileError, match="no such file"):
        load_driver(tmp_path / "missing.pt")


def test_yardstick_races_once_then_reads_the_cache(torcs_install: None, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from torcs_lab.training import yardstick

    monkeypatch.setenv("TORCS_LAB_CACHE", str(tmp_path))
    best = yardstick.best_builtin_lap("g-track-1", "car1-trb1", robots=("berniw",))
    assert best is not None and best[0] == "berniw" and 30 < best[1] < 70
    monkeypatch.setattr("torcs_lab.training.baseline.run_baseline",
                        lambda *a, **k: pytest.fail("raced again instead of the cache"))
    assert yardstick.best_builtin_lap("g-track-1", "car1-trb1", robots=("berniw",)) == best


def test_one_pedal_agent_trains_exports_and_drives(torcs_robot: None, tmp_path: Path) -> None:
    from torcs_lab.agent import DDPGAgent
    from torcs_lab.training.laps import agent_file_lap

    cfg = RunConfig.model_validate({
        "tracks": ["g-track-1"], "steps": 200, "seed": 2, "pedals": "one", "control_hz": 10,
        "full_lock_kmh": 20.0,
        "episode": {"max_steps": 100},
        "agent": {"warmup_steps": 50, "batch_size": 16, "buffer_size": 1000, "n_step": 3,
                  "inverting_gradients": True,
                  "noise": {"theta": [0.6, 0.15], "mu": [0.0, 0.3], "sigma": [0.3, 0.15]}}})
    DDPGTrainer(device="cpu").train(cfg, LocalRunContext(checkpoint_dir=tmp_path / "run"))
    checkpoint = ckpt.agent_path(tmp_path / "run", ckpt.LATEST)
    agent = DDPGAgent.load(checkpoint)
    assert agent.action_dim == 2 and agent.output_activations == ["clip", "clip"]
    assert agent.buffer.size > 0 and agent.buffer.action_dim == 2
    assert agent.config.n_step == 3 and agent.buffer.size <= agent.total_steps
    out = export_agent(checkpoint, cfg, tmp_path / "pedal.agent.pt", source="one pedal")
    driver = load_driver(out)
    assert driver.meta.pedals == "one" and driver.act(np.zeros(driver.builder.dim)).shape == (2,)
    x = np.random.default_rng(3).standard_normal(driver.builder.dim).astype(np.float32) * 50
    np.testing.assert_allclose(driver.act(x), agent.act(x, explore=False), rtol=1e-5, atol=1e-6)
    assert driver.meta.full_lock_kmh == 20.0
    assert load_driver(checkpoint, cfg).meta.pedals == "one"
    report = drive_agent(driver, "g-track-1", 1)  # 200 steps: it barely moves, or stalls
    assert report.end in ("laps_done", "off_road", "turned", "stalled", "time_cap", "race_end")
    # the lap's telemetry has the accel and brake the pedal gave: never both at once
    frame = agent_file_lap(out, "g-track-1", 1).telemetry
    assert len(frame) > 0 and ((frame["accel"] > 0) & (frame["brake"] > 0)).sum() == 0
    assert frame["accel"].between(0, 1).all() and frame["brake"].between(0, 1).all()
    # and the steer the car got, within the speed's share of the lock
    limit = frame["speed_kmh"].map(lambda v: steer_scale(v, 20.0))
    assert (frame["steer"].abs() <= limit + 2e-3).all()  # (stored to 1e-4, speeds to 1e-2)


def test_an_actor_average_is_what_the_agent_file_and_the_checkpoint_drive(
        tmp_path: Path) -> None:
    """With ``agent.actor_average_updates`` the exported file and the checkpoint read as a
    driver hold the weight average (the deterministic policy), not the actor."""
    import torch

    from torcs_lab.common.control import action_layout
    from torcs_lab.training.parts import make_agent

    cfg = RunConfig.model_validate({"tracks": ["g-track-1"], "steps": 300,
                                    "agent": {"actor_average_updates": 4}})
    dim = make_observation_builder(cfg).dim
    layout = action_layout(cfg.pedals)
    low, high = np.array(layout.low), np.array(layout.high)
    agent = make_agent(cfg, dim, "cpu")
    assert agent.actor_average is not None
    with torch.no_grad():  # an average apart from the actor
        for p in agent.actor_average.parameters():
            p.add_(0.05)
    agent.save(tmp_path / "latest.pt")
    x = np.random.default_rng(0).standard_normal(dim).astype(np.float32)
    expect = agent.act(x, explore=False)
    out = export_agent(tmp_path / "latest.pt", cfg, tmp_path / "avg.agent.pt", source="avg")
    for driver in (load_driver(out), load_driver(tmp_path / "latest.pt", cfg)):
        np.testing.assert_allclose(driver.act(x), expect, rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        online = agent.actor(torch.from_numpy(x)[None])[0].numpy()
    assert not np.allclose(np.clip(online, low, high), expect, atol=1e-4)


def test_an_agent_file_keeps_the_speed_limit_its_checkpoint_was_trained_under(
        tmp_path: Path) -> None:
    """The trainer records each checkpoint's last training episode's limit; an exported file,
    a checkpoint read as a driver and ``evaluate`` drive under it. Older files read as None."""
    import json

    import torch
    from standin_env import StandInTorcsEnv

    from torcs_lab.training.evaluate import evaluate_checkpoint
    from torcs_lab.training.parts import make_agent

    limit = {"kind": "stepwise", "per": "step", "steps": [[0, 80.0], [200, 100.0], [400, 120.0]]}
    cfg = RunConfig.model_validate({"tracks": ["g-track-1"], "steps": 500, "control_hz": 10,
                                    "speed_limit_kmh": limit,
                                    "agent": {"actor_hidden": [16], "critic_hidden": [16, 16]}})
    agent = make_agent(cfg, make_observation_builder(cfg).dim, "cpu")
    d = tmp_path / "run"
    state = ckpt.TrainerState(episode=4, global_step=260, config_hash=cfg.config_hash(),
                              speed_limit_kmh=80.0)  # its last episode started before 200
    checkpoint = ckpt.write_checkpoint(d, ckpt.LATEST, agent, state, include_replay=False)
    out = export_agent(checkpoint, cfg, tmp_path / "limited.agent.pt", source="limited")
    driver = load_driver(out)
    assert driver.meta.speed_limit_kmh == 80.0
    assert load_driver(checkpoint, cfg).meta.speed_limit_kmh == 80.0
    env = driver.meta.env("g-track-1")
    try:
        assert env.speed_limit_kmh == 80.0
    finally:
        env.close()
    stand_in = StandInTorcsEnv("g-track-1", control_hz=10)
    evaluate_checkpoint(cfg, checkpoint, ["g-track-1"], 1, env=stand_in)
    assert stand_in.speed_limit_kmh == 80.0 and stand_in.closed
    # no limit recorded: the one in force at the checkpoint's step; no step: the run's end
    ckpt.write_checkpoint(d, ckpt.BEST, agent,
                          ckpt.TrainerState(episode=5, global_step=410,
                                            config_hash=cfg.config_hash()),
                          include_replay=False)
    best = export_agent(ckpt.agent_path(d, ckpt.BEST), cfg, tmp_path / "b.pt", source="b")
    assert load_driver(best).meta.speed_limit_kmh == 120.0
    agent.save(tmp_path / "bare.pt")
    bare = export_agent(tmp_path / "bare.pt", cfg, tmp_path / "bare.agent.pt", source="bare")
    assert load_driver(bare).meta.speed_limit_kmh == cfg.final_speed_limit() == 120.0
    # a run without a limit: none, whatever the checkpoint says
    plain = RunConfig.model_validate({**cfg.model_dump(mode="json"), "speed_limit_kmh": None})
    assert load_driver(checkpoint, plain).meta.speed_limit_kmh is None
    # a file written before the speed limit existed reads as None (the same version)
    st = torch.load(out, weights_only=True)
    meta = json.loads(st["meta"])
    del meta["speed_limit_kmh"]
    st["meta"] = json.dumps(meta)
    torch.save(st, tmp_path / "old.agent.pt")
    assert load_driver(tmp_path / "old.agent.pt").meta.speed_limit_kmh is None
