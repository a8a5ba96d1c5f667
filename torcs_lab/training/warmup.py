"""Replay warm-up from a scripted driver (``scripted_warmup_steps`` in the run config).

DDPG learns off-policy from whatever is in its replay, but an actor that starts at full
throttle (the sigmoid, or the pedal's tanh, saturates within the first thousands of
updates) rarely shows its critic what braking or a slower corner is worth: the paper's
noise keeps the brake at 0 and clips away noise above full throttle. So the first
episodes of a run can be driven by the scripted driver of
:func:`torcs_lab.torcs.controllers.scripted_action` instead: it follows the track axis at a
target speed drawn per episode, braking whenever it is faster, with a little steering
noise, and leaves the road where that speed is too much for a corner. Its transitions go
into the replay like the agent's own, and the agent updates on them as usual from
``agent.warmup_steps`` on; the agent drives once ``scripted_warmup_steps`` steps are done
(whole episodes: an episode that starts before the mark is driven to its end).

Each episode's target speed and noise come from the run's seed and the episode number,
so a resumed run (which restarts the episode in flight) drives it identically.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from torcs_lab.common.config import RunConfig
from torcs_lab.common.control import join_pedals, steer_scale

SPEED_RANGE_KMH = (60.0, 180.0)
"""Target speeds, uniform per episode: slow enough to lap, fast enough to crash."""
STEER_NOISE = 0.05
"""Standard deviation of the Gaussian noise on the scripted steering, per step."""


class ScriptedEpisode:
    """The scripted driver for one episode, acting in the agent's action layout."""

    def __init__(self, target_kmh: float, rng: np.random.Generator, pedals: str,
                 full_lock_kmh: float | None = None) -> None:
        from torcs_lab.torcs.controllers import scripted_action

        self.target_kmh = float(target_kmh)
        self._rng = rng
        self._drive = scripted_action
        self._one_pedal = pedals == "one"
        self.full_lock_kmh = full_lock_kmh

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        steer, accel, brake = (float(v) for v in self._drive(obs, self.target_kmh))
        steer += STEER_NOISE * float(self._rng.standard_normal())
        # in the agent's units: the env scales the steer down at speed (full_lock_kmh)
        steer /= steer_scale(float(obs["speedX"][0]), self.full_lock_kmh)
        steer = min(1.0, max(-1.0, steer))
        if self._one_pedal:
            return np.array([steer, join_pedals(accel, brake)], dtype=np.float32)
        return np.array([steer, accel, brake], dtype=np.float32)


class ScriptedWarmup:
    """Which episodes of a run the scripted driver drives, and how."""

    def __init__(self, config: RunConfig) -> None:
        self.steps = config.scripted_warmup_steps
        self.seed = config.seed
        self.pedals = config.pedals
        self.full_lock_kmh = config.full_lock_kmh

    def episode(self, index: int, global_step: int) -> ScriptedEpisode | None:
        """The driver of episode ``index`` starting at ``global_step``; None: the agent's."""
        if global_step >= self.steps:
            return None
        rng = np.random.default_rng([self.seed, index, 0x5C21])
        return ScriptedEpisode(float(rng.uniform(*SPEED_RANGE_KMH)), rng, self.pedals,
                               self.full_lock_kmh)


def drives(driver: ScriptedEpisode | None, agent: Any, obs: dict[str, np.ndarray],
           x: np.ndarray) -> np.ndarray:
    """This step's action: the scripted driver's when there is one, else the agent's
    (with its exploration)."""
    return driver.act(obs) if driver is not None else agent.act(x, explore=True)
