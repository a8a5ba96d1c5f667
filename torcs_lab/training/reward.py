"""The reward of Ganesh et al. (2016), as used by the paper (section 4.4).

Per control step, with ``theta`` the angle between the car's heading and the
track axis, ``Vx`` the car's forward speed and ``trackPos`` its lateral position
(0 on the centre line, +-1 on the edges)::

    R = w_speed * Vx * cos(theta) - w_lat * |Vx * sin(theta)| - w_center * |Vx| * |trackPos|

Beyond the paper, three optional terms (all off by default, so the paper's agent is
unchanged): ``+ w_progress * V_track``, the speed along the track from the gain of
``distRaced``, which rewards getting round the track wherever the car is across it (the
paper's future work asks for a reward that lets the agent leave the centre line);
``- w_offroad * |Vx|`` while ``|trackPos| > 1``; and a factor ``scale`` on the whole sum::

    R' = scale * (R + w_progress * V_track - w_offroad * |Vx| * [|trackPos| > 1])

and ``center_band`` (0 by default): in ``R``'s centre term ``|trackPos|`` becomes
``max(0, |trackPos| - center_band)``, a band around the centre line the car may use for a
racing line at no cost, the penalty's slope unchanged beyond it.

``steer`` (0 by default) is a steering cost, ``- w_steer * |Vx| * u^2`` inside the scaled sum,
with ``u`` the step's steer action in [-1, 1] (the only term that reads the action). Why:
the agents saw at the wheel (+-0.5 of the lock at 10 Hz on the straights at 140-180 km/h)
where a fast corner needs ~0.07: the square prices the saw (at 150 km/h, w_steer = 1: 37
of the speed term's 150 per step) and leaves a steady corner's steer almost free (0.7).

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

from torcs_lab.common.config import Reward, RunConfig, scheduled_value

KMH_PER_MS = 3.6


@dataclass(frozen=True)
class RewardWeights:
    """The weights of one episode (schedules already evaluated)."""

    speed: float = 1.0
    lateral: float = 1.0
    center: float = 1.0
    progress: float = 0.0
    offroad: float = 0.0
    scale: float = 1.0
    center_band: float = 0.0
    steer: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The paper's three weights, plus any extra term that is switched on."""
        out = {"speed": self.speed, "lateral": self.lateral, "center": self.center}
        for name, off in (("progress", 0.0), ("offroad", 0.0), ("scale", 1.0),
                          ("center_band", 0.0), ("steer", 0.0)):
            if getattr(self, name) != off:
                out[name] = getattr(self, name)
        return out


def weights_at(reward: Reward, episode: int, step: int = 0) -> RewardWeights:
    """The reward weights for (0-based) ``episode``, which starts at environment step
    ``step``, from the config's numbers or schedules."""
    return RewardWeights(
        speed=scheduled_value(reward.speed, episode, step),
        lateral=scheduled_value(reward.lateral, episode, step),
        center=scheduled_value(reward.center, episode, step),
        progress=scheduled_value(reward.progress, episode, step),
        offroad=scheduled_value(reward.offroad, episode, step),
        scale=reward.scale,
        center_band=reward.center_band,
        steer=scheduled_value(reward.steer, episode, step),
    )


def ganesh_reward(speed_x_kmh: float, angle_rad: float, track_pos: float,
                  weights: RewardWeights, units: str = "kmh",
                  track_speed_kmh: float = 0.0, steer: float = 0.0) -> float:
    """One step's reward (the formula in the module docstring; its only home).

    ``speed_x_kmh`` in km/h as SCR reports it, converted when ``units == "ms"``;
    ``track_speed_kmh``: the speed along the track (for the ``progress`` term); ``steer``:
    the step's steer action (for the ``steer`` term).
    """
    if units == "ms":
        vx, vt = speed_x_kmh / KMH_PER_MS, track_speed_kmh / KMH_PER_MS
    elif units == "kmh":
        vx, vt = speed_x_kmh, track_speed_kmh
    else:
        raise ValueError(f"reward units {units!r}: allowed are 'kmh' and 'ms'")
    r = (weights.speed * vx * math.cos(angle_rad)
         - weights.lateral * abs(vx * math.sin(angle_rad))
         - weights.center * abs(vx) * max(0.0, abs(track_pos) - weights.center_band))
    if weights.progress:
        r += weights.progress * vt
    if weights.offroad and abs(track_pos) > 1.0:
        r -= weights.offroad * abs(vx)
    if weights.steer:
        r -= weights.steer * abs(vx) * steer * steer
    return r * weights.scale


class GaneshReward:
    """The reward bound to one episode's weights; called with an SCR observation dict and
    the action that led to it.

    Reads ``speedX`` (km/h), ``angle`` (rad) and ``trackPos`` from the observation, and
    for the ``progress`` term ``distRaced`` (m): its gain since the previous call over
    one control step of ``1 / control_hz`` s (0 on the first call of an episode). The
    ``steer`` term reads the action's first value (the steer); it needs the action.
    """

    __slots__ = ("weights", "units", "_kmh_per_m", "_last_dist")

    def __init__(self, weights: RewardWeights, units: str = "kmh",
                 control_hz: float = 50.0) -> None:
        if units not in ("kmh", "ms"):
            raise ValueError(f"reward units {units!r}: allowed are 'kmh' and 'ms'")
        self.weights, self.units = weights, units
        self._kmh_per_m = control_hz * KMH_PER_MS  # metres per step -> km/h
        self._last_dist: float | None = None

    def __call__(self, obs: Mapping[str, np.ndarray],
                 action: np.ndarray | None = None) -> float:
        # Plain floats: math on 1-element numpy arrays costs microseconds per op.
        steer = 0.0
        if self.weights.steer:
            if action is None:
                raise ValueError("the reward's steer term prices the steer action: call the "
                                 "reward with the action")
            steer = float(action[0])
        vt = 0.0
        if self.weights.progress:
            dist = float(obs["distRaced"][0])
            if self._last_dist is not None:
                vt = (dist - self._last_dist) * self._kmh_per_m
            self._last_dist = dist
        return ganesh_reward(float(obs["speedX"][0]), float(obs["angle"][0]),
                             float(obs["trackPos"][0]), self.weights, self.units, vt, steer)


def episode_reward(config: RunConfig, episode: int, step: int = 0) -> GaneshReward:
    """The reward function of (0-based) ``episode`` of a run, which starts at its
    environment step ``step``."""
    return GaneshReward(weights_at(config.reward, episode, step), config.reward.units,
                        config.control_hz)
