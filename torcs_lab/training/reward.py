"""The reward of Ganesh et al. (2016), as used by the paper (section 4.4).

Per control step, with ``theta`` the angle between the car's heading and the
track axis, ``Vx`` the car's forward speed and ``trackPos`` its lateral position
(0 on the centre line, +-1 on the edges)::

    R = w_speed * Vx * cos(theta) - w_lat * |Vx * sin(theta)| - w_center * |Vx| * |trackPos|

The paper writes the first term as ``|Vx cos(theta)|``; we keep the sign so that
driving backwards along the track is penalised, not rewarded (the two agree
whenever the car moves forwards and ``|theta| < 90 deg``, which the default
termination rule enforces anyway).

``Vx`` is in km/h as the SCR protocol reports it (``units = "kmh"``, the default
and what gym_torcs-style implementations use) or in m/s (``units = "ms"``, which
scales every term by 1/3.6). The choice is part of the stored run config.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from torcs_lab.common.config import Reward, scheduled_value

KMH_PER_MS = 3.6


@dataclass(frozen=True)
class RewardWeights:
    """The three weights of one episode (schedules already evaluated)."""

    speed: float = 1.0
    lateral: float = 1.0
    center: float = 1.0

    def as_dict(self) -> dict[str, float]:
        return {"speed": self.speed, "lateral": self.lateral, "center": self.center}


def weights_at(reward: Reward, episode: int) -> RewardWeights:
    """The reward weights for (0-based) ``episode`` from the config's numbers or schedules."""
    return RewardWeights(
        speed=scheduled_value(reward.speed, episode),
        lateral=scheduled_value(reward.lateral, episode),
        center=scheduled_value(reward.center, episode),
    )


def ganesh_reward(speed_x_kmh: float, angle_rad: float, track_pos: float,
                  weights: RewardWeights, units: str = "kmh") -> float:
    """One step's reward (the formula in the module docstring; its only home).

    ``speed_x_kmh`` in km/h as SCR reports it, converted when ``units == "ms"``.
    """
    if units == "ms":
        vx = speed_x_kmh / KMH_PER_MS
    elif units == "kmh":
        vx = speed_x_kmh
    else:
        raise ValueError(f"reward units {units!r}: allowed are 'kmh' and 'ms'")
    return (weights.speed * vx * math.cos(angle_rad)
            - weights.lateral * abs(vx * math.sin(angle_rad))
            - weights.center * abs(vx) * abs(track_pos))


class GaneshReward:
    """The reward bound to one episode's weights; called with an SCR observation dict.

    Reads ``speedX`` (km/h), ``angle`` (rad) and ``trackPos`` from the observation.
    """

    __slots__ = ("weights", "units")

    def __init__(self, weights: RewardWeights, units: str = "kmh") -> None:
        if units not in ("kmh", "ms"):
            raise ValueError(f"reward units {units!r}: allowed are 'kmh' and 'ms'")
        self.weights, self.units = weights, units

    def __call__(self, obs: Mapping[str, np.ndarray]) -> float:
        # Plain floats: math on 1-element numpy arrays costs microseconds per op.
        return ganesh_reward(float(obs["speedX"][0]), float(obs["angle"][0]),
                             float(obs["trackPos"][0]), self.weights, self.units)
