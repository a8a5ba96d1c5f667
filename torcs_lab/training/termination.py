"""The trainer's early-termination rules (``RunConfig.termination``).

TorcsEnv only reports the race engine's own end of the car's race; everything
else (the paper's "turned more than 90 degrees from the track axis", leaving the
road, being stuck) is decided here from the SCR observation, one step at a time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

import numpy as np

from torcs_lab.common.config import Termination

TURNED = "turned"
OFF_ROAD = "off_road"
NO_PROGRESS = "no_progress"
TIME_LIMIT = "time_limit"
RACE_END = "race_end"
STOPPED = "stopped"
RUN_END = "run_end"
ENV_ERROR = "env_error"


class TerminationMonitor:
    """Checks one episode's observations against the termination rules.

    ``check(obs)`` returns the reason (``"turned"``, ``"off_road"``,
    ``"no_progress"``) or ``None``; call ``reset()`` at each episode start.
    The no-progress rule compares ``distRaced`` now with ``no_progress_steps``
    steps ago, so it cannot fire in an episode's first ``no_progress_steps`` steps.
    """

    def __init__(self, rules: Termination) -> None:
        self._turned = math.radians(rules.turned_deg) if rules.turned_deg is not None else None
        self._off_road = rules.off_road
        self._window = rules.no_progress_steps
        self._min_m = rules.no_progress_m
        self._dist: deque[float] = deque(maxlen=(self._window or 0) + 1)

    def reset(self) -> None:
        self._dist.clear()

    def check(self, obs: Mapping[str, np.ndarray]) -> str | None:
        if self._turned is not None and abs(float(obs["angle"][0])) > self._turned:
            return TURNED
        if self._off_road and abs(float(obs["trackPos"][0])) > 1.0:
            return OFF_ROAD
        if self._window is not None:
            d = float(obs["distRaced"][0])
            self._dist.append(d)
            if len(self._dist) == self._dist.maxlen and d - self._dist[0] < self._min_m:
                return NO_PROGRESS
        return None
