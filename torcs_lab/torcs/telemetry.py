"""Recording drives: an agent's through :class:`~torcs_lab.torcs.env.TorcsEnv`, a built-in
robot's through the torcslab robot in recorder mode.

Both give a table with the columns of :data:`torcs_lab.db.telemetry.COLUMNS`, one row
per control step (agent) or robot tick (built-in robot), pairing the state the driver saw
with the command it then gave.

- Agents: :class:`DriveRecorder`. Before each ``env.step(action)`` call
  ``recorder.add(obs, action, info)``; positions come from the robot's ``pose``
  extension of the state message (``env.pose()``).
- Built-in robots (berniw, inferno, ...; not our code): the race gets one more driver,
  a torcslab car started with ``TORCS_LAB_RECORD=<file>``. That car drives nothing: it
  wraps the drive function of every other robot in the race (the race engine calls
  robots through function pointers in their ``tRobotItf``) so that after each of their
  drive calls the car's state and commands are appended to the file, then takes itself
  out of the race before the green light (eliminated: the simulation lifts it off the
  grid and out of collision detection). It sits behind the robot on the grid and
  leaves before anyone moves: the robot's lap times are identical to a race alone
  (checked by the tests). :func:`read_recording` reads the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from torcs_lab.db.telemetry import lap_numbers, normalise

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["DriveRecorder", "Recording", "read_recording", "RECORDING_FORMAT"]

RECORDING_FORMAT = "torcs-lab-recording"
# the recorder's field -> the telemetry column (the rest share names via _RENAME)
_RENAME = {"time": "time_s", "curLapTime": "lap_time_s", "distFromStart": "dist_from_start_m",
           "distRaced": "dist_raced_m", "speed": "speed_kmh", "trackPos": "track_pos"}
_OBS = ("curLapTime", "distFromStart", "distRaced", "speedX", "gear", "trackPos", "damage",
        "rpm")


class DriveRecorder:
    """Collects one agent drive, step by step (see the module docstring).

    ``env``: the :class:`~torcs_lab.torcs.env.TorcsEnv` driven (for ``env.pose()``); its
    server must send the ``pose`` extension (our robot does) for positions, else they
    are NaN.
    """

    def __init__(self, env: Any):
        self.env = env
        self._rows: list[tuple[float, ...]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, obs: dict[str, np.ndarray], action: Any, info: dict[str, Any]) -> None:
        """The state ``obs`` (with its ``info``) and the ``action`` about to be sent, recorded
        as the command the car gets (``env.command``: one pedal as its accel and brake, the
        steer within the steering limit)."""
        steer, accel, brake, _gear = self.env.command(action)
        pose = self.env.pose()
        x, y, z, yaw = pose if pose is not None else (np.nan,) * 4
        cur, dfs, dr, spd, gear, tp, dmg, rpm = (
            float(obs[k][0]) if k in obs else np.nan for k in _OBS)  # (a server may lack some)
        t = float(info.get("sim_time", np.nan)) if info else np.nan
        self._rows.append((t, cur, dfs, dr, x, y, z, yaw, spd, steer, accel, brake, gear,
                           tp, dmg, rpm))

    def frame(self) -> pd.DataFrame:
        """The drive so far as a telemetry table (:data:`~torcs_lab.db.telemetry.COLUMNS`)."""
        import pandas as pd

        names = ["time_s", "lap_time_s", "dist_from_start_m", "dist_raced_m", "x", "y", "z",
                 "yaw", "speed_kmh", "steer", "accel", "brake", "gear", "track_pos", "damage",
                 "rpm"]
        arr = np.asarray(self._rows, dtype=np.float64).reshape(-1, len(names))
        df = pd.DataFrame(arr, columns=names)
        df["lap"] = lap_numbers(df["lap_time_s"].to_numpy())
        return normalise(df)


class Recording:
    """What the recorder wrote: the recorded cars (index, module, driver index, name, car)
    and their samples."""

    def __init__(self, header: dict[str, Any], data: np.ndarray):
        self.header = header
        self.fields: list[str] = list(header["fields"])
        self.cars: list[dict[str, Any]] = list(header.get("cars", []))
        self._data = data

    def frame(self, car_index: int | None = None) -> pd.DataFrame:
        """The telemetry table of one recorded car (default: the first)."""
        import pandas as pd

        if car_index is None:
            if not self.cars:
                raise ValueError("the recording holds no car")
            car_index = int(self.cars[0]["index"])
        rows = self._data[self._data[:, self.fields.index("car")] == car_index]
        df = pd.DataFrame(rows.astype(np.float64), columns=self.fields).drop(columns=["car"])
        df = df.rename(columns=_RENAME).drop(columns=["lap"])
        df["lap"] = lap_numbers(df["lap_time_s"].to_numpy())
        return normalise(df)


def read_recording(path: Path) -> Recording:
    """Read the file a torcslab recorder wrote (a JSON header line, then float32 rows)."""
    data = Path(path).read_bytes()
    nl = data.find(b"\n")
    if nl < 0:
        raise ValueError(f"{path}: no recording header (the recorder never started)")
    header = json.loads(data[:nl])
    if header.get("format") != RECORDING_FORMAT or header.get("version") != 1:
        raise ValueError(f"{path}: not a version-1 torcs-lab recording")
    n = len(header["fields"])
    body = data[nl + 1:]
    usable = len(body) // (4 * n) * 4 * n  # a race killed mid-write leaves a partial row
    arr = np.frombuffer(body[:usable], dtype="<f4").reshape(-1, n)
    return Recording(header, arr)
