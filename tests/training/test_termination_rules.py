"""The trainer's termination rules on hand-made observations."""

from __future__ import annotations

import math

import numpy as np

from torcs_lab.common.config import Termination
from torcs_lab.training.termination import NO_PROGRESS, OFF_ROAD, TURNED, TerminationMonitor


def _obs(angle: float = 0.0, pos: float = 0.0, dist: float = 0.0) -> dict[str, np.ndarray]:
    return {"angle": np.array([angle], np.float32), "trackPos": np.array([pos], np.float32),
            "distRaced": np.array([dist], np.float32)}


def test_turned_more_than_90_degrees() -> None:
    m = TerminationMonitor(Termination())
    assert m.check(_obs(angle=math.radians(89.0))) is None
    assert m.check(_obs(angle=math.radians(-91.0))) == TURNED
    assert TerminationMonitor(Termination(turned_deg=45)).check(_obs(angle=0.8)) == TURNED
    assert TerminationMonitor(Termination(turned_deg=None)).check(_obs(angle=3.0)) is None


def test_off_road_only_when_enabled() -> None:
    assert TerminationMonitor(Termination()).check(_obs(pos=1.5)) is None
    m = TerminationMonitor(Termination(off_road=True))
    assert m.check(_obs(pos=-0.99)) is None
    assert m.check(_obs(pos=-1.01)) == OFF_ROAD


def test_no_progress_over_a_window() -> None:
    rules = Termination(no_progress_steps=3, no_progress_m=1.0)
    m = TerminationMonitor(rules)
    # 0.2 m per step: 0.6 m over 3 steps < 1 m, decided once 3 steps have passed
    assert [m.check(_obs(dist=d)) for d in (0.0, 0.2, 0.4, 0.6)] == [None, None, None,
                                                                     NO_PROGRESS]
    m = TerminationMonitor(rules)
    assert all(m.check(_obs(dist=0.5 * i)) is None for i in range(20))
    # reset forgets the previous episode's distances
    m.reset()
    assert [m.check(_obs(dist=d)) for d in (100.0, 100.0, 100.0)] == [None, None, None]
