"""``TorcsEnv``: the real TORCS simulator as a lockstep gymnasium environment.

Each ``reset()`` launches a fresh headless ``torcs-bin`` race (console mode, no
window, not paced to the wall clock) whose only car is driven by the torcslab
robot; every ``step()`` is one UDP round trip: the action goes out, the robot
applies it for ``50 / control_hz`` robot ticks (0.02 s each) and answers with the
next observation. The simulation waits for every action (lockstep).

Observations are dicts keyed by the SCR protocol's names, in the protocol's units
(angle rad, speeds km/h, distances m, rpm); see :data:`OBS_BOUNDS`.

Automatic gearbox (unless ``manual_gear``), from the current observation: gear 1
when the car is in neutral or reverse (as at the start); shift up when rpm > 8500
(gear < 6), down when rpm < 4000 (gear > 1). With car1-trb1's ratios (3.0, 1.9,
1.4, 1.1, 0.9, ...; limiter 9152 rpm) an upshift lands above 4000 rpm and a
downshift below 8500 rpm, so it never hunts.
"""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torcs_lab.common.sensors import DEFAULT_ANGLES, STATE_SIZES
from torcs_lab.torcs import install, launcher, scr, tracks
from torcs_lab.torcs.errors import (
    ProtocolError,
    TorcsCrashed,
    TorcsError,
    TorcsNotInstalled,
    TorcsTimeout,
)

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
]

ROBOT_TICK_S = 0.02
"""Nominal simulated seconds between robot calls (TORCS' RCM_MAX_DT_ROBOTS). The race
engine calls robots after 10 or 11 physics steps of 2 ms, ~0.021 s on average, so
``info["sim_time"]`` is taken from the lap clock instead of step counts."""
UP_RPM = 8500.0
DOWN_RPM = 4000.0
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

_ACTION_NAMES = ("steer", "accel", "brake", "gear")
PRELAUNCH = os.environ.get("TORCS_LAB_PRELAUNCH", "1") != "0"
"""Start each next episode's torcs-bin in the background while the current one runs, so
``reset()`` only swaps it in (~ms instead of ~20-50 ms). ``TORCS_LAB_PRELAUNCH=0`` turns
it off (then each env holds one torcs-bin instead of two)."""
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


def _parse_server(server: str) -> tuple[str, int]:
    host, sep, port_s = server.rpartition(":")
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ValueError(f"server {server!r}: expected 'host:port' with a port in 1..65535")
    return host, int(port_s)


def auto_gear(gear: float, rpm: float) -> int:
    """The env's automatic gearbox (see the module docstring; ``step`` inlines it)."""
    g = int(gear)
    if g < 1:
        return 1
    if rpm > UP_RPM and g < 6:
        return g + 1
    if rpm < DOWN_RPM and g > 1:
        return g - 1
    return g


class TorcsEnv(gym.Env):
    """The real TORCS 1.3.7 simulator, one car, lockstep SCR control.

    Args:
        track: track name (see ``torcs-lab tracks``); ``reset(options={"track": ...})``
            switches it for that and later episodes.
        control_hz: control rate; must divide 50 (the robot repeats each action for
            ``50 / control_hz`` robot ticks of 0.02 s).
        angles: the 19 range-finder angles in degrees (positive = right of the car's
            heading), sent in the SCR handshake; default -90..90 in steps of 10.
        manual_gear: the action's 4th element is the gear (-1..6) instead of the
            automatic gearbox.
        car: TORCS car name (``cars/<car>`` in the data folder).
        timeout_s: how long both sides wait for each other (handshake, each step).
        server: ``"host:port"`` of an SCR server started elsewhere (e.g. ``torcs-lab
            torcs serve``); then no TORCS is launched and ``track``/``car`` are the
            server's business.
        reward_fn: ``obs -> float``; the reward is 0.0 without it.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        track: str = "g-track-1",
        *,
        control_hz: float = 50.0,
        angles: Sequence[float] | None = None,
        manual_gear: bool = False,
        car: str = install.DEFAULT_CAR,
        timeout_s: float = 10.0,
        server: str | None = None,
        reward_fn: Callable[[dict[str, np.ndarray]], float] | None = None,
    ):
        super().__init__()
        if (
            not isinstance(control_hz, int | float)
            or not math.isfinite(control_hz)
            or control_hz <= 0
            or control_hz > 50
        ):
            raise ValueError(
                f"control_hz {control_hz!r}: must be in (0, 50] and divide 50 (50, 25, 10, 5, ...)"
            )
        k = 50.0 / control_hz
        if abs(k - round(k)) > 1e-9:
            raise ValueError(
                f"control_hz {control_hz!r}: must divide 50 (50, 25, 10, 5, ...): "
                "the robot repeats each action for 50/control_hz robot ticks"
            )
        if not isinstance(timeout_s, int | float) or not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError(f"timeout_s {timeout_s!r}: must be a positive number of seconds")
        self.angles = tuple(float(a) for a in (DEFAULT_ANGLES if angles is None else angles))
        scr.init_message(self.angles)  # validates count and range
        self.server = _parse_server(server) if server is not None else None
        if self.server is None:
            tracks.find_track(track)  # UnknownTrackError lists the installed tracks
        self.track = track
        self.control_hz = float(control_hz)
        self.action_repeat = int(round(k))
        self.manual_gear = bool(manual_gear)
        self.car = car
        self.timeout_s = float(timeout_s)
        self.reward_fn = reward_fn
        self.laps = launcher.DEFAULT_LAPS

        n_act = 4 if self.manual_gear else 3
        low = np.array([-1.0, 0.0, 0.0, -1.0][:n_act], dtype=np.float32)
        high = np.array([1.0, 1.0, 1.0, 6.0][:n_act], dtype=np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = _observation_space()

        self._proc: launcher.TorcsProcess | None = None
        self._other: launcher.TorcsProcess | None = None  # runs the standby race
        self._standby: tuple[scr.SCRClient, tuple] | None = None
        self._last_key: tuple | None = None
        self._client: scr.SCRClient | None = None
        self._parser = scr.StateParser()
        self._idx: dict[str, int] = {}
        self._layout_seen: object = None
        fast, _ = scr._accelerators()
        self._format = fast.format_action if fast is not None else scr.format_action
        self._obs: dict[str, np.ndarray] | None = None
        self._flat: np.ndarray | None = None
        self._done = False
        self._steps = 0
        self._lap_times: list[float] = []
        self._lap_sum = 0.0
        self._best = None
        self._termination: str | None = None
        self._prev_cur = 0.0

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict]:
        """Start a new race and return ``(obs, info)`` at the green light.

        Each episode is a fresh torcs-bin race (pre-launched in the background when the
        track is unchanged, see :data:`PRELAUNCH`); a crashed or hung race of the last
        episode does not matter.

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
        self._best: float | None = None
        self._termination = None
        self._done = False
        self._prev_cur = 0.0
        data = self._start_episode()
        self._set_obs(data)
        self._prev_cur = float(self._flat[self._idx["curLapTime"]])
        return self._obs, self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Apply ``[steer, accel, brake]`` (+ gear) for one control step (K robot ticks).

        Returns ``(obs, reward, terminated, truncated, info)``; ``terminated`` when the race
        engine ended the car's race (``info["termination"]`` says why; ``obs`` is then the
        last observation), ``truncated`` always False. Raises ``ValueError`` for a bad
        action, :class:`TorcsTimeout` / :class:`TorcsCrashed` when the race fails.
        """
        client = self._client
        if client is None or self._obs is None or self._done:
            if self._done and self._obs is not None:
                raise TorcsError(
                    f"step() after the episode ended ({self._termination}); call reset()"
                )
            raise TorcsError("step() before reset()")
        steer, accel, brake, gear = self._action(action)
        msg = self._format(steer, accel, brake, gear, 0.0, 0, 0)
        # the hot path talks to the socket directly; errors are sorted out in _io_error
        try:
            if client.spin_s:
                client.send(msg)
                data = client.recv()
            else:
                sock = client.sock
                sock.send(msg)
                data = sock.recv(16384)
        except (OSError, TorcsError) as e:
            self._io_error(e)
        if not data or data[0] == 42:  # b"*...": a special message
            self._special(data)
            return self._obs, self._reward(), True, False, self._info()
        self._steps += 1
        self._set_obs(data)
        cur = self._flat.item(self._i_cur)
        if cur < self._prev_cur - 1e-6:  # the lap clock restarted: a lap is complete
            lap = self._flat.item(self._i_last)
            self._lap_times.append(lap)
            self._lap_sum += lap
            self._best = lap if self._best is None else min(self._best, lap)
        self._prev_cur = cur
        return self._obs, self._reward(), False, False, self._info()

    def _io_error(self, e: BaseException) -> None:
        """A failed send/recv of a step: raise the specific error (never returns)."""
        if isinstance(e, TorcsTimeout | TimeoutError):
            self._hung()
        if isinstance(e, TorcsCrashed | ConnectionError):
            self._crashed()
        raise e

    def close(self) -> None:
        """Stop the race and free the instance folder; safe to call twice.

        With ``server=...`` the server's running race is ended (meta=1) instead.
        """
        if self.server is not None and self._client is not None and not self._done:
            with contextlib.suppress(TorcsError):
                self._client.send(scr.format_action(0.0, 0.0, 0.0, 0, meta=1))
        self._end_episode()
        if self._standby is not None:
            self._standby[0].close()
            self._standby = None
        for proc in (self._proc, self._other):
            if proc is not None:
                proc.close()
        self._proc = self._other = None

    # ------------------------------------------------------------------ internals

    def _action(self, action: Any) -> tuple[float, float, float, int]:
        n = 4 if self.manual_gear else 3
        try:
            if type(action) is np.ndarray and action.shape == (n,):
                vals = action.tolist()
            else:
                vals = [float(v) for v in np.ravel(np.asarray(action, dtype=object))]
        except (TypeError, ValueError) as e:
            raise ValueError(
                f"action {action!r}: expected numbers [steer, accel, brake"
                f"{', gear' if self.manual_gear else ''}]"
            ) from e
        if len(vals) != n:
            raise ValueError(
                f"action has {len(vals)} values, expected {n}: [steer, accel, "
                f"brake{', gear' if self.manual_gear else ''}]"
            )
        steer, accel, brake = vals[0], vals[1], vals[2]
        # chained comparisons are False for NaN: one test per value, no function calls
        if not (-_INF < steer < _INF and -_INF < accel < _INF and -_INF < brake < _INF):
            for name, v in zip(_ACTION_NAMES, vals, strict=False):
                if not math.isfinite(v):
                    raise ValueError(f"action {name} = {v}: must be finite")
        steer = -1.0 if steer < -1.0 else (1.0 if steer > 1.0 else steer)
        accel = 0.0 if accel < 0.0 else (1.0 if accel > 1.0 else accel)
        brake = 0.0 if brake < 0.0 else (1.0 if brake > 1.0 else brake)
        if self.manual_gear:
            g = vals[3]
            if not math.isfinite(g):
                raise ValueError(f"action gear = {g}: must be finite")
            g = int(round(g))
            return steer, accel, brake, -1 if g < -1 else (6 if g > 6 else g)
        # automatic gearbox (see the module docstring), inlined: this runs every step
        flat = self._flat
        gear = int(flat.item(self._i_gear))
        rpm = flat.item(self._i_rpm)
        if gear < 1:
            gear = 1
        elif rpm > UP_RPM and gear < 6:
            gear += 1
        elif rpm < DOWN_RPM and gear > 1:
            gear -= 1
        return steer, accel, brake, gear

    def _set_obs(self, data: bytes) -> None:
        # one new buffer per step, 19 views into it: stored observations never change
        self._flat, self._obs = self._parser.parse_obs(data)
        if self._parser._layout is not self._layout_seen:  # first message, or a new layout
            self._layout_seen = self._parser._layout
            idx = self._idx = {name: s.start for name, s in self._parser.slices().items()}
            self._i_cur, self._i_last = idx["curLapTime"], idx["lastLapTime"]
            self._i_gear, self._i_rpm = idx["gear"], idx["rpm"]
            self._i_dist, self._i_dmg = idx["distRaced"], idx["damage"]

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

    def _special(self, data: bytes) -> None:
        if data.startswith(scr.SHUTDOWN):
            self._termination = scr.shutdown_reason(data)
            self._done = True
            self._end_episode(kill=False)
            return
        if data.startswith(scr.TIMEOUT):
            self._end_episode()
            self._robot_timeout()
        if data.startswith(scr.RESTART):
            self._termination = "restart"
            self._done = True
            self._end_episode(kill=False)
            return
        raise ProtocolError(f"unexpected message from the SCR server: {data[:80]!r}")

    def _recv(self) -> bytes:
        try:
            return self._client.recv()
        except TorcsCrashed:
            self._crashed()
        except TorcsTimeout:
            self._hung()
        raise AssertionError("unreachable")

    def _hung(self) -> NoReturn:
        """Nothing came from TORCS in time: a crash if the process is gone, else a hang."""
        if self._proc is not None and not self._proc.alive():
            self._crashed()
        self._end_episode()
        raise TorcsTimeout(
            f"TORCS sent nothing for {self.timeout_s:g} s (hung); the race was killed, call reset()"
        ) from None

    def _crashed(self) -> None:
        detail, rc = "", None
        if self._proc is not None:
            if self._proc.alive():  # connection refused but alive: give it a moment to exit
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.proc.wait(timeout=0.5)
            rc = self._proc.returncode()
            tail = self._proc.log_tail()
            detail = f" (exit status {rc}); log {self._proc.log_path}:\n{tail}"
        self._end_episode()
        if rc == launcher.EXIT_ACTION_TIMEOUT:
            self._robot_timeout()
        raise TorcsCrashed(f"torcs-bin stopped in the middle of the episode{detail}")

    def _robot_timeout(self) -> None:
        raise TorcsTimeout(
            f"the robot waited more than timeout_s={self.timeout_s:g} s for an "
            "action and ended the race; call reset() (raise timeout_s if the "
            "agent needs longer between steps)"
        )

    def _end_episode(self, kill: bool = True) -> None:
        self._done = True
        if self._client is not None:
            self._client.close()
            self._client = None
        if kill and self._proc is not None:
            self._proc.kill()

    def _start_episode(self) -> bytes:
        if self.server is not None and self._client is not None and not self._done:
            # End the server's running race (SCR restart request); `torcs serve` then
            # starts the next one and we identify again.
            with contextlib.suppress(TorcsError):
                self._client.send(scr.format_action(0.0, 0.0, 0.0, 0, meta=1))
        self._end_episode()
        if self.server is not None:
            host, port = self.server
            self._client = scr.SCRClient(host, port, angles=self.angles, timeout_s=self.timeout_s)
            self._client.identify()
            return self._first_state()
        key = self._race_key()
        # Pre-launch only while consecutive episodes share a race setup: a trainer that
        # cycles tracks would otherwise pay for a useless start-up every episode.
        repeat_setup = self._last_key is None or key == self._last_key
        self._last_key = key
        standby, self._standby = self._standby, None
        if standby is not None:
            client, skey = standby
            if skey == key and self._other is not None and self._other.alive():
                # The standby race has loaded while the last episode ran: swap it in.
                self._proc, self._other = self._other, self._proc
                self._client = client
                try:
                    self._client.identify(alive=self._proc.alive)
                    data = self._first_state()
                except TorcsError:
                    self._end_episode()  # start afresh below
                else:
                    self._prelaunch(key)
                    return data
            else:
                client.close()
                if self._other is not None:
                    self._other.kill()
        data = self._start_fresh(key)
        if repeat_setup:
            self._prelaunch(key)
        return data

    def _race_key(self) -> tuple:
        return (self.track, self.car, self.action_repeat, self.timeout_s, self.laps, self.angles)

    def _launch(self, proc: launcher.TorcsProcess, connect_ms: int) -> scr.SCRClient:
        port = launcher.free_udp_port()
        client = scr.SCRClient("127.0.0.1", port, angles=self.angles, timeout_s=self.timeout_s)
        spec = launcher.RaceSpec(
            track=self.track,
            car=self.car,
            port=port,
            repeat=self.action_repeat,
            timeout_ms=int(self.timeout_s * 1000),
            connect_ms=connect_ms,
            laps=self.laps,
            client_port=client.local_port,
        )
        try:
            proc.start(spec)
        except BaseException:
            client.close()
            raise
        return client

    def _prelaunch(self, key: tuple) -> None:
        """Start the next episode's race now, so that the next reset() finds it loaded."""
        if not PRELAUNCH:
            return
        try:
            if self._other is None:
                self._other = launcher.TorcsProcess()
            # it waits for our handshake as long as it takes (it dies with us)
            self._standby = (self._launch(self._other, connect_ms=0), key)
        except (TorcsError, OSError, ValueError):
            self._standby = None

    def _start_fresh(self, key: tuple) -> bytes:
        if self._proc is None:
            self._proc = launcher.TorcsProcess()
        last_err: TorcsError | None = None
        for _attempt in range(3):  # a port taken between choosing and binding: try another
            self._client = self._launch(self._proc, connect_ms=int(self.timeout_s * 1000))
            try:
                self._client.identify(alive=self._proc.alive)
                return self._first_state()
            except TorcsCrashed as e:
                tail = self._proc.log_tail()
                last_err = TorcsCrashed(f"{e}; log {self._proc.log_path}:\n{tail}")
                self._end_episode()
                if "cannot bind" not in tail:
                    break
            except TorcsTimeout:
                self._end_episode()
                raise
        assert last_err is not None
        raise last_err

    def _first_state(self) -> bytes:
        data = self._recv()
        if data[:1] == b"*":
            raise ProtocolError(f"expected the first state message, got {data[:80]!r}")
        self._done = False
        return data

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        with contextlib.suppress(Exception):
            self.close()
