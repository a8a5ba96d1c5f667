"""How an agent drives the car: the action vector and the control rate.

The robot is called every 0.02 s of simulated time (50 Hz); a control rate below
that repeats each action for ``action_repeat(control_hz)`` robot ticks.

Two pedal layouts (``pedals`` in the run config): ``separate`` is the paper's action,
(steer, accel, brake) with accel and brake each in [0, 1]; ``one`` is (steer, pedal), one
axis in [-1, 1] that is the throttle above 0 and the brake below it. With ``one`` an agent
cannot press both pedals at once, and an exploration noise centred on the pedal's mean
brakes as often as it lifts: the paper's noise (brake mu -0.1, sigma 0.05) keeps the
separate brake at 0 for the whole run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

ROBOT_HZ = 50.0
"""Robot calls per simulated second (TORCS' RCM_MAX_DT_ROBOTS = 0.02 s)."""

ACTION_NAMES: tuple[str, ...] = ("steer", "accel", "brake")
ACTION_LOW: tuple[float, ...] = (-1.0, 0.0, 0.0)
ACTION_HIGH: tuple[float, ...] = (1.0, 1.0, 1.0)
OUTPUT_ACTIVATIONS: tuple[str, ...] = ("tanh", "sigmoid", "sigmoid")
"""The actor's output squashing per action (paper section 3): steer in [-1, 1] (tanh),
accel and brake in [0, 1] (sigmoid)."""


Pedals = Literal["separate", "one"]
PEDALS: tuple[str, ...] = get_args(Pedals)


@dataclass(frozen=True)
class ActionLayout:
    """The agent's action vector for a pedal layout: names, bounds, output squashing."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    activations: tuple[str, ...]

    @property
    def dim(self) -> int:
        return len(self.names)


def action_layout(pedals: str = "separate") -> ActionLayout:
    """The action vector an agent outputs with ``pedals`` (``separate`` or ``one``)."""
    if pedals == "separate":
        return ActionLayout(ACTION_NAMES, ACTION_LOW, ACTION_HIGH, OUTPUT_ACTIVATIONS)
    if pedals == "one":
        return ActionLayout(("steer", "pedal"), (-1.0, -1.0), (1.0, 1.0), ("tanh", "tanh"))
    raise ValueError(f"pedals = {pedals!r}; allowed: {', '.join(PEDALS)}")


def split_pedal(pedal: float) -> tuple[float, float]:
    """(accel, brake) of the one-pedal axis: the throttle above 0, the brake below."""
    return (pedal, 0.0) if pedal > 0.0 else (0.0, -pedal)


def join_pedals(accel: float, brake: float) -> float:
    """The one-pedal value of an (accel, brake) pair: throttle minus brake."""
    return accel - brake


def steer_scale(speed_kmh: float, full_lock_kmh: float | None) -> float:
    """The share of the steering lock that a steer action of +-1 gives at ``speed_kmh``
    (``full_lock_kmh`` in the run config; None: always 1, the paper's action).

    Up to ``full_lock_kmh`` it is the full lock; above, ``(full_lock_kmh / speed) ** 2``.
    The square follows the grip: the steady turn the tyres can hold has a lateral
    acceleration v^2 * curvature of at most ~1.5 g, and a wheel angle ~ wheelbase *
    curvature, so the angle the grip allows falls as 1 / v^2 (car1-trb1, 2.6 m wheelbase,
    0.37 rad lock: full lock is all the grip holds at ~40 km/h; 60 km/h leaves ~2.5x the
    grip-limited angle at every speed for correcting a slide). A full-lock action at 160
    km/h, which spins the car, becomes 14 % of the lock, and the exploration noise on the
    steer shrinks with the speed in the same way.
    """
    if full_lock_kmh is None:
        return 1.0
    v = abs(speed_kmh)
    return 1.0 if v <= full_lock_kmh else (full_lock_kmh / v) ** 2


def limited_accel(accel: float, speed_kmh: float, limit_kmh: float | None) -> float:
    """The throttle the car gets under a speed limit (``speed_limit_kmh`` in the run config;
    None: ``accel`` as it is, the paper's car): a rev limiter on the forward speed
    ``speed_kmh`` (``speedX``). At or above ``limit_kmh`` the throttle is 0, below it the
    agent's ``accel`` is unchanged; the brake and the steer are not touched, so the agent
    still steers and brakes, and coasts back under the limit when it lifts."""
    if limit_kmh is None or speed_kmh < limit_kmh:
        return accel
    return 0.0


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
