"""Training episodes that start along the lap (``random_start`` in the run config).

Every TORCS race starts on the grid, and with the early end of a training episode (off
road, stuck) most episodes end in the first corners that the policy cannot yet take: the
replay then holds the first kilometre of each track many times over and its later corners
rarely, while an evaluation on an unseen track needs all of them. Racing agents trained in
simulators start their episodes at points spread along the track for this reason (Fuchs et
al. 2021, Gran Turismo Sport: cars spawned at random positions on the course). TORCS cannot
place a car, so the scripted driver of :func:`torcs_lab.torcs.controllers.scripted_action`
takes the car there: with probability ``random_start`` an episode begins with a lead-in
in which it drives from the grid, at a target speed drawn per episode, for a distance
drawn uniformly over the lap; then the agent takes over at that spot and speed.

The lead-in's steps are simulator time only: not in the step budget, the replay, the
episode's return, length or distance, and no update runs during them (the run's
``TrainStats.lead_in_steps`` counts them). The draws come from the run's seed and the
episode number, so a resumed run (which restarts the episode in flight) drives the same
lead-in. Evaluations and ``drive`` start on the grid as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from torcs_lab.common.config import RunConfig
from torcs_lab.common.control import steer_scale
from torcs_lab.training.warmup import ScriptedEpisode

LEAD_IN_KMH = (50.0, 80.0)
"""Target speeds of the lead-in, uniform per episode: slow enough for the scripted driver,
which does not look ahead, to take every corner of the training tracks."""
HANDOVER_TRACK_POS = 0.9
"""The agent takes over early when the scripted driver gets this close to the edge."""
LOOKAHEAD_DECEL = 3.0
"""m/s^2: the lead-in holds a speed from which it could stop within the free road ahead
(the longest of the three forward range finders), so it slows for a hairpin it sees."""
STEER_GAIN_ANGLE, STEER_GAIN_POS = 2.0, 1.0
"""The lead-in's steering: towards the track's heading and back to the centre line."""
STALL_SPEED_FRACTION = 0.5
"""The lead-in gives up (the agent takes over) after the steps its distance takes at this
fraction of the slowest target speed: a car stuck against a wall does not drive on."""


@dataclass
class LeadInPlan:
    """One episode's lead-in: how far and how fast the scripted driver goes first."""

    distance_m: float
    target_kmh: float
    control_hz: float
    driver: ScriptedEpisode

    @property
    def max_steps(self) -> int:
        """The steps the distance takes at a crawl: beyond them the car is stuck."""
        slowest_ms = LEAD_IN_KMH[0] / 3.6 * STALL_SPEED_FRACTION
        return int((self.distance_m / slowest_ms + 10.0) * self.control_hz)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The scripted driver's action, its target lowered to what the road ahead allows."""
        track = obs["track"]
        mid = len(track) // 2
        free_m = max(1.0, float(track[max(0, mid - 1) : mid + 2].max()))
        self.driver.target_kmh = min(self.target_kmh,
                                     3.6 * math.sqrt(2.0 * LOOKAHEAD_DECEL * free_m))
        action = self.driver.act(obs)
        # firmer than the warm-up driver's steering (which may leave the road: that is its
        # purpose), so that the hairpins of the training tracks are taken too
        steer = (STEER_GAIN_ANGLE * float(obs["angle"][0])
                 - STEER_GAIN_POS * float(obs["trackPos"][0]))
        steer /= steer_scale(float(obs["speedX"][0]), self.driver.full_lock_kmh)
        action[0] = min(1.0, max(-1.0, steer))
        return action


@dataclass
class Handover:
    """Where the agent takes over: the observation, the env's info, the lead-in's steps."""

    obs: dict[str, np.ndarray]
    info: dict[str, Any]
    steps: int


class RandomStart:
    """Which training episodes start along the lap, and how far along."""

    def __init__(self, config: RunConfig) -> None:
        self.probability = config.random_start
        self.seed = config.seed
        self.pedals = config.pedals
        self.full_lock_kmh = config.full_lock_kmh
        self.control_hz = config.control_hz

    def plan(self, index: int, lap_m: float) -> LeadInPlan | None:
        """The lead-in of episode ``index`` on a lap of ``lap_m`` metres; None: the grid."""
        if self.probability <= 0.0 or not math.isfinite(lap_m) or lap_m <= 0.0:
            return None
        rng = np.random.default_rng([self.seed, index, 0x1EAD])
        if float(rng.random()) >= self.probability:
            return None
        distance = float(rng.uniform(0.0, lap_m))
        target = float(rng.uniform(*LEAD_IN_KMH))
        return LeadInPlan(distance, target, self.control_hz,
                          ScriptedEpisode(target, rng, self.pedals, self.full_lock_kmh))


def lap_length_m(track: str) -> float:
    """The track's lap, from its XML (NaN for a name TORCS does not have: no lead-in)."""
    from torcs_lab.torcs.tracks import find_track

    try:
        return float(find_track(track).length_m)
    except ValueError:  # UnknownTrackError: a stand-in's made-up track
        return math.nan


def lead_in(env: Any, obs: dict[str, np.ndarray], info: dict[str, Any],
            plan: LeadInPlan) -> Handover | None:
    """Drive ``plan`` from the reset's ``obs``; the handover, or None when the env ended the
    race during the lead-in (the caller starts the episode on the grid instead)."""
    start = float(obs["distRaced"][0])
    steps = 0
    while (float(obs["distRaced"][0]) - start < plan.distance_m and steps < plan.max_steps
           and abs(float(obs["trackPos"][0])) < HANDOVER_TRACK_POS):
        obs, _, done, _, info = env.step(plan.act(obs))
        steps += 1
        if done:
            return None
    return Handover(obs, info, steps)


def agent_laps(info: dict[str, Any], laps_before: int) -> int:
    """Line crossings since the agent took over (``laps_before`` -1: it drove from the
    grid, every lap is its own)."""
    laps = int(info.get("laps", 0) or 0)
    return laps if laps_before < 0 else max(0, laps - laps_before)


def agent_best_lap(info: dict[str, Any], laps_before: int) -> float | None:
    """The best lap the agent drove whole: after a lead-in, the lap in which it took over
    was partly the scripted driver's and does not count."""
    times = list(info.get("lap_times") or [])
    if laps_before < 0:
        best = info.get("best_lap")
        times = [best] if best is not None else []
    else:
        times = times[laps_before + 1 :]
    own = [float(t) for t in times if t is not None and math.isfinite(float(t)) and t > 0]
    return min(own) if own else None
