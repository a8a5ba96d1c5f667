"""``TorcsEnv.send_action`` + ``receive``: a step split in two, with work in between (what
the trainer does with its gradient update), on the real TORCS simulator."""

from __future__ import annotations

import time

import numpy as np
import pytest

from torcs_lab.common.sensors import STATE_FIELDS
from torcs_lab.torcs.controllers import scripted_action
from torcs_lab.torcs.env import TorcsEnv, TorcsError

pytestmark = pytest.mark.torcs


def _flat(obs: dict) -> np.ndarray:
    return np.concatenate([obs[k] for k in STATE_FIELDS])


def test_split_steps_give_the_same_episode_as_step() -> None:
    """The simulator is deterministic: the same actions through step() and through
    send_action() / busy work / receive() give bitwise the same observations and infos."""
    env = TorcsEnv("g-track-1")
    try:
        runs = []
        for split in (False, True):
            obs, _ = env.reset()
            rng = np.random.default_rng(3)
            seq, infos = [], []
            for i in range(300):
                a = scripted_action(obs) + rng.normal(0, 0.2, 3).astype(np.float32)
                if split:
                    env.send_action(a)
                    if i % 3 == 0:  # the simulator runs meanwhile: work, then read
                        t0 = time.perf_counter()
                        while time.perf_counter() - t0 < 0.002:
                            pass
                    obs, r, term, trunc, info = env.receive()
                else:
                    obs, r, term, trunc, info = env.step(a)
                assert not term and not trunc and r == 0.0
                seq.append(_flat(obs))
                infos.append((info["step"], info["sim_time"], info["distance_raced"]))
            runs.append((np.array(seq), infos))
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        assert runs[0][1] == runs[1][1]
    finally:
        env.close()


def test_split_step_misuse_is_an_error() -> None:
    env = TorcsEnv("g-track-1")
    try:
        with pytest.raises(TorcsError, match=r"send_action\(\) before reset"):
            env.send_action([0.0, 0.5, 0.0])
        with pytest.raises(TorcsError, match="receive.. without send_action"):
            env.receive()
        obs, _ = env.reset()
        env.send_action(scripted_action(obs))
        with pytest.raises(TorcsError, match=r"send_action\(\) twice"):
            env.send_action(scripted_action(obs))
        with pytest.raises(TorcsError, match=r"send_action\(\) twice"):
            env.step(scripted_action(obs))
        obs, *_ = env.receive()
        with pytest.raises(ValueError, match="expected 3"):
            env.send_action([0.0])  # a bad action is refused before anything is sent
        obs, *_ = env.step(scripted_action(obs))  # still in step
        env.send_action(scripted_action(obs))
        obs, _ = env.reset()  # a reset drops the unanswered action
        env.send_action(scripted_action(obs))
        obs, _, term, _, info = env.receive()
        assert not term and info["step"] == 1
    finally:
        env.close()
