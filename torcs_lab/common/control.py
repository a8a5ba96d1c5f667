"""How an agent drives the car: the action vector and the control rate.

The robot is called every 0.02 s of simulated time (50 Hz); a control rate below
that repeats each action for ``action_repeat(control_hz)`` robot ticks.
"""

from __future__ import annotations

import math

ROBOT_HZ = 50.0
"""Robot calls per simulated second (TORCS' RCM_MAX_DT_ROBOTS = 0.02 s)."""

ACTION_NAMES: tuple[str, ...] = ("steer", "accel", "brake")
ACTION_LOW: tuple[float, ...] = (-1.0, 0.0, 0.0)
ACTION_HIGH: tuple[float, ...] = (1.0, 1.0, 1.0)
OUTPUT_ACTIVATIONS: tuple[str, ...] = ("tanh", "sigmoid", "sigmoid")
"""The actor's output squashing per action (paper section 3): steer in [-1, 1] (tanh),
accel and brake in [0, 1] (sigmoid)."""


def action_repeat(control_hz: float) -> int:
    """Robot ticks per control step; ``ValueError`` unless ``control_hz`` divides 50."""
    if (not isinstance(control_hz, int | float) or isinstance(control_hz, bool)
            or not math.isfinite(control_hz) or not 0 < control_hz <= ROBOT_HZ):
        raise ValueError(f"control_hz = {control_hz!r}: must be in (0, 50] and divide 50 "
                         "(50, 25, 10, 5, ...)")
    k = ROBOT_HZ / control_hz
    if abs(k - round(k)) > 1e-9:
        raise ValueError(f"control_hz = {control_hz!r}: must divide 50 (50, 25, 10, 5, ...): "
                         "the robot repeats each action for 50/control_hz robot ticks")
    return int(round(k))
