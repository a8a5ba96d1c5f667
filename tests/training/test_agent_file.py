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
    # the same weights; the agent may act through the native update's own kernels
    np.testing.assert_allclose(driver.act(x), agent.act(x, explore=False), rtol=1e-5, atol=1e-6)
    # a checkpoint drives too when the run's config says how it observes
    assert load_driver(checkpoint, cfg).builder.dim == make_observation_builder(cfg).dim
    report = drive_agent(driver, "g-track-2", 1, builtin=("berniw", 53.4))
    assert report.track == "g-track-2" and report.distance_m >= 0 and report.agent == "test run"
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
