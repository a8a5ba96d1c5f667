"""``TorcsEnv``: the real TORCS simulator as a lockstep gymnasium environment.

Each ``reset()`` starts a fresh headless ``torcs-bin`` race (console mode, no
window, not paced to the wall clock) whose only car is driven by the torcslab
robot; every ``step()`` is one UDP round trip: the action goes out, the robot
applies it for ``50 / control_hz`` robot ticks (0.02 s each) and answers with the
next observation. The simulation waits for every action (lockstep). ``step()`` is
``send_action()`` then ``receive()``: a caller that splits it works while the simulator
runs the control step (the trainer runs its gradient update there).

Two parts: ``TorcsEnv`` (this module) is the gymnasium API and the episode's
bookkeeping: spaces, action parsing and clipping, the automatic gearbox, lap times
and the info dict. The races themselves (launching, pre-launching the next one,
port retries, the external-server mode, crash and hang diagnosis) belong to its
:class:`~torcs_lab.torcs.race.RaceSupervisor`, ``env.race``.

Observations are dicts keyed by the SCR protocol's names, in the protocol's units
(angle rad, speeds km/h, distances m, rpm); see :data:`OBS_BOUNDS`.

Automatic gearbox (:func:`auto_gear`, unless ``manual_gear``), from the current
observation: gear 1 when the car is in neutral or reverse (as at the start); shift
up when rpm > 8500 (gear < 6), down when rpm < 4000 (gear > 1). With car1-trb1's
ratios (3.0, 1.9, 1.4, 1.1, 0.9, ...; limiter 9152 rpm) an upshift lands above
4000 rpm and a downshift below 8500 rpm, so it never hunts.
"""

from __future__ import annotations

import contextlib
import math
import os
import weakref
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torcs_lab.common.control import (
    ACTION_HIGH,
    ACTION_LOW,
    ROBOT_HZ,
    action_layout,
    action_repeat,
    split_pedal,
    steer_scale,
)
from torcs_lab.common.sensors import DEFAULT_ANGLES, STATE_SIZES
from torcs_lab.torcs import install, launcher, scr, tracks
from torcs_lab.torcs.errors import (
    ProtocolError,
    TorcsCrashed,
    TorcsError,
    TorcsNotInstalled,
    TorcsTimeout,
)
from torcs_lab.torcs.race import RaceSetup, RaceSupervisor, parse_server

__all__ = [
    "TorcsEnv",
    "TorcsError",
    "TorcsNotInstalled",
    "TorcsTimeout",
    "TorcsCrashed",
    "ProtocolError",
    "OBS_BOUNDS",
    "ROBOT_TICK_S",
    "UP_RPM",
    "DOWN_RPM",
    "auto_gear",
]

ROBOT_TICK_S = 1.0 / ROBOT_HZ
"""Nominal simulated seconds between robot calls (TORCS' RCM_MAX_DT_ROBOTS). The race
engine calls robots after 10 or 11 physics steps of 2 ms, ~0.021 s on average, so
``info["sim_time"]`` is taken from the lap clock instead of step counts."""
UP_RPM = 8500.0
DOWN_RPM = 4000.0
GEAR_MIN, GEAR_MAX = -1, 6
"""The manual gearbox's range (the action's 4th value with ``manual_gear``)."""
_ANGLE_MAX = math.pi + 1e-5  # the robot prints 6 decimals: 3.141593 > pi
_INF = math.inf

OBS_BOUNDS: dict[str, tuple[float, float]] = {
    "angle": (-_ANGLE_MAX, _ANGLE_MAX),
    "curLapTime": (-_INF, _INF),
    "damage": (0.0, _INF),
    "distFromStart": (0.0, _INF),
    "distRaced": (-_INF, _INF),
    "fuel": (0.0, _INF),
    "gear": (-1.0, 7.0),
    "lastLapTime": (0.0, _INF),
    "opponents": (0.0, 200.0),
    "racePos": (1.0, _INF),
    "rpm": (0.0, _INF),
    "speedX": (-_INF, _INF),
    "speedY": (-_INF, _INF),
    "speedZ": (-_INF, _INF),
    "track": (-1.0, 200.0),
    "trackPos": (-_INF, _INF),
    "wheelSpinVel": (-_INF, _INF),
    "z": (-_INF, _INF),
    "focus": (-1.0, 200.0),
}
"""Range of each observation field (physical/protocol units)."""

# the clipping bounds of steer, accel, brake (torcs_lab.common.control), unpacked once
(_STEER_LO, _ACCEL_LO, _BRAKE_LO), (_STEER_HI, _ACCEL_HI, _BRAKE_HI) = ACTION_LOW, ACTION_HIGH
_RESET_OPTIONS = ("track", "laps")


def _observation_space() -> spaces.Dict:
    return spaces.Dict(
        {
            name: spaces.Box(
                np.float32(lo), np.float32(hi), shape=(STATE_SIZES[name],), dtype=np.float32
            )
            for name, (lo, hi) in OBS_BOUNDS.items()
        }
    )


def auto_gear(gear: float, rpm: float) -> int:
    """The env's automatic gearbox (see the module docstring): the gear to send."""
    g = int(gear)
    if g < 1:
        return 1
    if rpm > UP_RPM and g < 6:
        return g + 1
    if rpm < DOWN_RPM and g > 1:
        return g - 1
    return g



ENV_TIMEOUT_S = "TORCS_LAB_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 10.0


def default_timeout_s() -> float:
    """``$TORCS_LAB_TIMEOUT_S`` (seconds) if set, else 10; ValueError names a bad value."""
    raw = os.environ.get(ENV_TIMEOUT_S)
    if raw is None:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"${ENV_TIMEOUT_S} = {raw!r}: must be a positive number of seconds")
    return value

class TorcsEnv(gym.Env):
    """The real TORCS 1.3.7 simulator, one car, lockstep SCR control.

    Args:
        track: track name (see ``torcs-lab tracks``); ``reset(options={"track": ...})``
            switches it for that and later episodes.
        control_hz: control rate; must divide 50 (the robot repeats each action for
            ``50 / control_hz`` robot ticks of 0.02 s).
        angles: the 19 range-finder angles in degrees (positive = right of the car's
            heading), sent in the SCR handshake; default -90..90 in steps of 10.
        manual_gear: the action's last element is the gear (-1..6) instead of the
            automatic gearbox.
        pedals: ``separate`` (the action is [steer, accel, brake]) or ``one`` ([steer,
            pedal], the pedal in [-1, 1]: throttle above 0, brake below; see
            :mod:`torcs_lab.common.control`).
        full_lock_kmh: above this speed (the last observation's ``speedX``) a steer of
            +-1 is ``(full_lock_kmh / speed) ** 2`` of the steering lock
            (:func:`~torcs_lab.common.control.steer_scale`); None: always the full lock.
        speed_limit_kmh: a rev limiter: at or above this speed (the last observation's
            ``speedX``) the throttle is 0, the steer and brake untouched
            (:func:`~torcs_lab.common.control.limited_accel`); None: no limit. The
            ``speed_limit_kmh`` attribute may be set (validated) between episodes, as the
            trainer does for a limit that rises over the run.
        car: TORCS car name (``cars/<car>`` in the data folder).
        timeout_s: how long both sides wait for each other (handshake, each step), in wall
            time; default ``$TORCS_LAB_TIMEOUT_S`` or 10 s (raise it for a machine so busy
            that a learner may not run for seconds, or for training that is paused with
            SIGSTOP: the robot's wait keeps counting while it is stopped).
        server: ``"host:port"`` of an SCR server started elsewhere (e.g. ``torcs-lab
            torcs serve``); then no TORCS is launched and ``track``/``car`` are the
            server's business.
        reward_fn: ``obs -> float``; the reward is 0.0 without it.

    ``env.race`` (:class:`~torcs_lab.torcs.race.RaceSupervisor`) runs the races.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        track: str = "g-track-1",
        *,
        control_hz: float = 50.0,
        angles: Sequence[float] | None = None,
        manual_gear: bool = False,
        pedals: str = "separate",
        full_lock_kmh: float | None = None,
        speed_limit_kmh: float | None = None,
        car: str = install.DEFAULT_CAR,
        timeout_s: float | None = None,
        server: str | None = None,
        reward_fn: Callable[[dict[str, np.ndarray]], float] | None = None,
    ):
        super().__init__()
        self.action_repeat = action_repeat(control_hz)  # ValueError naming control_hz
        layout = action_layout(pedals)  # ValueError naming pedals
        if timeout_s is None:
            timeout_s = default_timeout_s()
        if not isinstance(timeout_s, int | float) or not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError(f"timeout_s {timeout_s!r}: must be a positive number of seconds")
        self.angles = tuple(float(a) for a in (DEFAULT_ANGLES if angles is None else angles))
        scr.init_message(self.angles)  # validates count and range
        self.server = parse_server(server) if server is not None else None
        if self.server is None:
            tracks.find_track(track)  # UnknownTrackError lists the installed tracks
        self.track = track
        self.control_hz = float(control_hz)
        self.manual_gear = bool(manual_gear)
        self.pedals = pedals
        self._one_pedal = pedals == "one"
        if full_lock_kmh is not None and not (isinstance(full_lock_kmh, int | float)
                                              and math.isfinite(full_lock_kmh)
                                              and full_lock_kmh > 0):
            raise ValueError(f"full_lock_kmh = {full_lock_kmh!r}: must be a positive speed in "
                             "km/h, or None for the full lock at every speed")
        self.full_lock_kmh = None if full_lock_kmh is None else float(full_lock_kmh)
        self.speed_limit_kmh = speed_limit_kmh  # validated by the property's setter
        self.car = car
        self.timeout_s = float(timeout_s)
        self.reward_fn = reward_fn
        self.laps = launcher.DEFAULT_LAPS

        gear = (GEAR_MIN,) if self.manual_gear else ()
        low = np.array([*layout.low, *gear], dtype=np.float32)
        high = np.array([*layout.high, *(GEAR_MAX,) * len(gear)], dtype=np.float32)
        self._action_names = (*layout.names, *(("gear",) if self.manual_gear else ()))
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = _observation_space()

        self.race = RaceSupervisor(self.server)
        self._client: scr.SCRClient | None = None  # the race's client, for the hot path
        # the parser tells us when it learns a layout (weakly: no env <-> parser cycle)
        on_layout = weakref.WeakMethod(self._on_layout)
        self._parser = scr.StateParser(on_layout=lambda slices: on_layout()(slices))
        self._format = scr.fast_action_formatter()
        self._obs: dict[str, np.ndarray] | None = None
        self._flat: np.ndarray | None = None
        self._done = False
        self._sent = False  # send_action() done, receive() not yet
        self._steps = 0
        self._lap_times: list[float] = []
        self._lap_sum = 0.0
        self._best: float | None = None
        self._termination: str | None = None
        self._prev_cur = 0.0

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict]:
        """Start a new race and return ``(obs, info)`` at the green light.

        Each episode is a fresh torcs-bin race (pre-launched in the background when the
        setup is unchanged, see :data:`torcs_lab.torcs.race.PRELAUNCH`); a crashed or
        hung race of the last episode does not matter.

        ``options``: ``track`` (name) switches the track; ``laps`` sets the race length
        (default 1000: episodes end by the trainer's rules, not the race's). The
        simulator is deterministic: ``seed`` only seeds ``self.np_random``.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(_RESET_OPTIONS))
        if unknown:
            raise ValueError(
                f"reset options {unknown}: unknown; allowed: {', '.join(_RESET_OPTIONS)}"
            )
        if "track" in options:
            name = options["track"]
            if self.server is None:
                tracks.find_track(name)
            self.track = name
        if "laps" in options:
            laps = options["laps"]
            if not isinstance(laps, int) or isinstance(laps, bool) or laps < 1:
                raise ValueError(f"reset option laps={laps!r}: must be an integer >= 1")
            self.laps = laps

        self._steps = 0
        self._lap_times = []
        self._lap_sum = 0.0
        self._best = None
        self._termination = None
        self._done = True  # until the new race has sent its first state
        self._sent = False
        self._client = None
        setup = RaceSetup(self.track, self.car, self.action_repeat, self.timeout_s, self.laps,
                          self.angles)
        data = self.race.start(setup)
        self._client = self.race.client
        self._done = False
        self._flat, self._obs = self._parser.parse_obs(data)
        self._prev_cur = self._flat.item(self._i_cur)
        return self._obs, self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Apply ``[steer, accel, brake]`` (+ gear) for one control step (K robot ticks).

        Returns ``(obs, reward, terminated, truncated, info)``; ``terminated`` when the race
        engine ended the car's race (``info["termination"]`` says why; ``obs`` is then the
        last observation), ``truncated`` always False. Raises ``ValueError`` for a bad
        action, :class:`TorcsTimeout` / :class:`TorcsCrashed` when the race fails.

        The same as :meth:`send_action` then :meth:`receive`.
        """
        self._send(action, "step")
        return self.receive()

    def send_action(self, action: Any) -> None:
        """The first half of :meth:`step`: check and send the action, and return at once.
        The simulator runs the control step meanwhile (the caller may work, e.g. run a
        gradient update); :meth:`receive` then returns what ``step`` would have. Exactly
        one ``receive`` must follow each ``send_action``."""
        self._send(action, "send_action")

    def _send(self, action: Any, call: str) -> None:
        client = self._client
        if client is None or self._obs is None or self._done or self._sent:
            self._not_ready(call)
        steer, accel, brake, gear = self.command(action)
        msg = self._format(steer, accel, brake, gear, 0.0, 0, 0)
        # the hot path talks to the socket directly; the race sorts errors out
        try:
            if client.spin_s:
                client.send(msg)
            else:
                client.sock.send(msg)
        except (OSError, TorcsError) as e:
            self._failed(e)
        self._sent = True

    def receive(self) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """The second half of :meth:`step`: wait for the observation that answers the
        action :meth:`send_action` sent; returns ``(obs, reward, terminated, truncated,
        info)`` as ``step`` does."""
        client = self._client
        if not self._sent or client is None:
            raise TorcsError("receive() without send_action() before it")
        self._sent = False
        try:
            data = client.recv() if client.spin_s else client.sock.recv(16384)
        except (OSError, TorcsError) as e:
            self._failed(e)
        if not data or data[0] == 42:  # b"*...": a special message
            self._race_ended(data)
            return self._obs, self._reward(), True, False, self._info()
        self._steps += 1
        self._flat, self._obs = self._parser.parse_obs(data)
        cur = self._flat.item(self._i_cur)
        if cur < self._prev_cur - 1e-6:  # the lap clock restarted: a lap is complete
            lap = self._flat.item(self._i_last)
            self._lap_times.append(lap)
            self._lap_sum += lap
            self._best = lap if self._best is None else min(self._best, lap)
        self._prev_cur = cur
        return self._obs, self._reward(), False, False, self._info()

    def close(self) -> None:
        """Stop the race and free the instance folder; safe to call twice.

        With ``server=...`` the server's running race is ended (meta=1) instead.
        """
        self.race.close()
        self._done = True
        self._sent = False
        self._client = None

    # ------------------------------------------------------------------ internals

    def _not_ready(self, call: str) -> NoReturn:
        if self._sent:
            raise TorcsError("send_action() twice: receive() the answer to the first")
        if self._done and self._obs is not None:
            raise TorcsError(f"{call}() after the episode ended ({self._termination}); "
                             "call reset()")
        raise TorcsError(f"{call}() before reset()")

    def _failed(self, e: BaseException) -> NoReturn:
        """A step's send/recv failed: the race raises the specific error."""
        try:
            self.race.diagnose(e)
        finally:
            self._done = not self.race.running

    def _race_ended(self, data: bytes) -> None:
        """A special message instead of a state: the termination reason, or an error."""
        try:
            self._termination = self.race.end_reason(data)
        finally:
            self._done = not self.race.running

    def command(self, action: Any) -> tuple[float, float, float, int]:
        """The (steer, accel, brake, gear) that ``action`` sends to the car now: clipped to
        the bounds, one pedal split, the steering limit and the speed limit at the last
        observed speed, the gear chosen (what telemetry records as the command the car got).
        Raises ``ValueError`` for a malformed or non-finite action."""
        names = self._action_names
        n = len(names)
        try:
            if type(action) is np.ndarray and action.shape == (n,):
                vals = action.tolist()
            else:
                vals = [float(v) for v in np.ravel(np.asarray(action, dtype=object))]
        except (TypeError, ValueError) as e:
            raise ValueError(f"action {action!r}: expected numbers [{', '.join(names)}]") from e
        if len(vals) != n:
            raise ValueError(f"action has {len(vals)} values, expected {n}: [{', '.join(names)}]")
        if self._one_pedal:  # a NaN or infinite pedal gives a NaN or infinite accel or brake
            steer, (accel, brake) = vals[0], split_pedal(vals[1])
        else:
            steer, accel, brake = vals[0], vals[1], vals[2]
        # chained comparisons are False for NaN: one test per value, no function calls
        if not (-_INF < steer < _INF and -_INF < accel < _INF and -_INF < brake < _INF):
            for name, v in zip(names, vals, strict=False):
                if not math.isfinite(v):
                    raise ValueError(f"action {name} = {v}: must be finite")
        steer = _STEER_LO if steer < _STEER_LO else (_STEER_HI if steer > _STEER_HI else steer)
        accel = _ACCEL_LO if accel < _ACCEL_LO else (_ACCEL_HI if accel > _ACCEL_HI else accel)
        brake = _BRAKE_LO if brake < _BRAKE_LO else (_BRAKE_HI if brake > _BRAKE_HI else brake)
        if self.full_lock_kmh is not None and self._flat is not None:
            steer *= steer_scale(self._flat.item(self._i_speed), self.full_lock_kmh)
        limit = self._speed_limit  # common.control.limited_accel, inlined: no throttle at
        if limit is not None and self._flat is not None \
                and not self._flat.item(self._i_speed) < limit:  # or above the limit
            accel = 0.0
        if self.manual_gear:
            g = vals[-1]
            if not math.isfinite(g):
                raise ValueError(f"action gear = {g}: must be finite")
            g = int(round(g))
            g = GEAR_MIN if g < GEAR_MIN else (GEAR_MAX if g > GEAR_MAX else g)
            return steer, accel, brake, g
        flat = self._flat
        return steer, accel, brake, auto_gear(flat.item(self._i_gear), flat.item(self._i_rpm))

    @property
    def speed_limit_kmh(self) -> float | None:
        """The rev limiter's speed in km/h (see the class docstring); None: no limit. May be
        set between episodes (or steps): it applies from the next action on."""
        return self._speed_limit

    @speed_limit_kmh.setter
    def speed_limit_kmh(self, value: float | None) -> None:
        if value is not None and not (isinstance(value, int | float)
                                      and not isinstance(value, bool)
                                      and math.isfinite(value) and value > 0):
            raise ValueError(f"speed_limit_kmh = {value!r}: must be a positive speed in km/h, "
                             "or None for no speed limit")
        self._speed_limit = None if value is None else float(value)

    def _on_layout(self, slices: dict[str, slice]) -> None:
        """The parser learnt a (new) message layout: where the fields we read lie."""
        self._i_cur, self._i_last = slices["curLapTime"].start, slices["lastLapTime"].start
        self._i_gear, self._i_rpm = slices["gear"].start, slices["rpm"].start
        self._i_speed = slices["speedX"].start
        self._i_dist, self._i_dmg = slices["distRaced"].start, slices["damage"].start
        pose = slices.get(scr.POSE_GROUP)  # the robot's extension; absent from other servers
        self._i_pose = pose.start if pose is not None and pose.stop - pose.start == 4 else None

    def pose(self) -> tuple[float, float, float, float] | None:
        """The car's world position (m) and heading (rad) at the last observation:
        ``(x, y, z, yaw)`` from the robot's ``pose`` extension of the state message; None
        before the first observation or from a server that does not send it."""
        i = getattr(self, "_i_pose", None)
        if i is None or self._flat is None:
            return None
        x, y, z, yaw = self._flat[i : i + 4].tolist()
        return x, y, z, yaw

    def _reward(self) -> float:
        return float(self.reward_fn(self._obs)) if self.reward_fn is not None else 0.0

    def _info(self) -> dict[str, Any]:
        flat = self._flat
        laps = self._lap_times
        return {
            "track": self.track,
            "step": self._steps,
            "sim_time": self._lap_sum + flat.item(self._i_cur),
            "distance_raced": flat.item(self._i_dist),
            "laps": len(laps),
            "lap_times": list(laps),
            "best_lap": self._best,
            "damage": flat.item(self._i_dmg),
            "termination": self._termination,
        }

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        with contextlib.suppress(Exception):
            self.close()
