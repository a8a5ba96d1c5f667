"""Fixtures of the telemetry tests: real TORCS, the robot, real recordings (made once)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def torcs_robot() -> None:
    """Skip unless TORCS and the built torcslab robot are there (`make setup`)."""
    from torcs_lab.torcs import install
    from torcs_lab.torcs.errors import TorcsNotInstalled

    try:
        install.ensure_overlay()
    except TorcsNotInstalled as e:
        pytest.skip(f"needs TORCS and the robot: {e}")


@pytest.fixture(scope="session")
def scripted_drive(torcs_robot: None) -> object:
    """A real drive with telemetry: the scripted driver, 1 lap of g-track-1 at 80 km/h (on
    the road all the way, ~98 s simulated)."""
    from torcs_lab.torcs.controllers import scripted_action
    from torcs_lab.torcs.env import TorcsEnv
    from torcs_lab.training.evaluate import drive

    class Identity:
        def build(self, obs: dict) -> dict:
            return obs

    env = TorcsEnv("g-track-1")
    try:
        return drive(env, scripted_action, Identity(), "g-track-1", 1, control_hz=50.0,
                     record=True)
    finally:
        env.close()


@pytest.fixture(scope="session")
def fast_drive(torcs_robot: None) -> object:
    """The scripted driver at 129 km/h on g-track-2: it leaves the road twice (T4, T5) and
    keeps going to complete the lap (~95 s)."""
    import functools

    from torcs_lab.torcs.controllers import scripted_action
    from torcs_lab.torcs.env import TorcsEnv
    from torcs_lab.training.evaluate import drive

    class Identity:
        def build(self, obs: dict) -> dict:
            return obs

    env = TorcsEnv("g-track-2")
    try:
        return drive(env, functools.partial(scripted_action, target_kmh=129.0), Identity(),
                     "g-track-2", 1, control_hz=50.0, keep_going=True, record=True)
    finally:
        env.close()


@pytest.fixture(scope="session")
def berniw_g2(torcs_robot: None) -> object:
    """berniw, 2 laps of g-track-2 in car1-trb1, recorded."""
    from torcs_lab.training.baseline import run_baseline

    return run_baseline("berniw", "g-track-2", 2, "car1-trb1", record=True)
