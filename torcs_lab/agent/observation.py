"""Observation vectors from the SCR sensor dict (paper section 4.3).

Order and scaling of the ``all`` mask (29 dims)::

    0       angle / pi                  (rad -> [-1, 1])
    1..19   track[0..18] / 200          (m; range finders from -90 to +90 deg, 9 = ahead)
    20      trackPos                    (0 centre, +-1 track edges; as is)
    21..23  speedX, speedY, speedZ / 300  (km/h)
    24..27  wheelSpinVel[0..3] / 100    (rad/s)
    28      rpm / 10000

``even`` keeps range finders 0, 2, ..., 18 and drops wheelSpinVel (16 dims); ``odd`` keeps
1, 3, ..., 17 (9 points straight ahead) and drops wheelSpinVel (15 dims); ``custom`` keeps
the given fields (always in the order above) and, for ``track``, the given indices (in the
order given). Off-road range-finder readings (-1) are passed through as -1 (not scaled), so
the sentinel stays distinguishable from a wall 0.2 m away.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from torcs_lab.common.sensors import (
    STATE_SIZES,
    mirror_map,
    observation_names,
    select_sensors,
)

if TYPE_CHECKING:  # pragma: no cover
    from torcs_lab.common.config import Sensors

_SCALES = {"angle": 1.0 / np.pi, "track": 1.0 / 200.0, "trackPos": 1.0, "speedX": 1.0 / 300.0,
           "speedY": 1.0 / 300.0, "speedZ": 1.0 / 300.0, "wheelSpinVel": 1.0 / 100.0,
           "rpm": 1.0 / 10000.0}


class ObservationBuilder:
    """Turns the env's sensor dict into a float32 vector for the agent."""

    def __init__(self, mask: str = "all", fields: Sequence[str] | None = None,
                 track_indices: Sequence[int] | None = None) -> None:
        keep, tidx = select_sensors(mask, fields, track_indices)  # ValueError names the key
        self.mask = mask
        self.fields: list[str] = keep
        self.track_indices: list[int] = tidx if "track" in keep else []

        # Plan: concatenate the kept fields in full, then one gather + one multiply.
        take: list[int] = []
        scale: list[float] = []
        track_pos: list[int] = []
        offset = 0
        for f in keep:
            n = STATE_SIZES[f]
            if f == "track":
                for i in self.track_indices:
                    track_pos.append(len(take))
                    take.append(offset + i)
                    scale.append(_SCALES[f])
            else:
                for j in range(n):
                    take.append(offset + j)
                    scale.append(_SCALES[f])
            offset += n
        self._src_len = offset
        self._take = np.asarray(take, dtype=np.intp)
        self._identity = take == list(range(offset))
        self._scale = np.asarray(scale, dtype=np.float32)
        self._track = slice(track_pos[0], track_pos[-1] + 1) if track_pos and \
            track_pos == list(range(track_pos[0], track_pos[-1] + 1)) else np.asarray(track_pos)
        self._has_track = bool(track_pos)
        self._probe = int(self._take[track_pos[0]]) if track_pos else -1  # a raw track index
        self._raw = np.empty(self._src_len, dtype=np.float32)
        self.names: list[str] = observation_names(mask, fields, track_indices)
        self.dim: int = len(self.names)

    @classmethod
    def from_schema(cls, sensors: Sensors) -> ObservationBuilder:
        """From a validated ``torcs_lab.common.config.Sensors``."""
        return cls(sensors.mask, sensors.fields, sensors.track_indices)

    def build(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The observation vector (float32, shape ``(dim,)``; a new array each call)."""
        raw = self._raw  # scratch only: the result below is a new array
        try:
            np.concatenate([obs[f] for f in self.fields], out=raw, casting="unsafe")
        except KeyError as e:
            raise KeyError(f"observation has no {e.args[0]!r}; it has: {sorted(obs)}") from None
        except ValueError:
            sizes = {f: np.shape(obs[f]) for f in self.fields}
            raise ValueError(f"observation fields have sizes {sizes}; expected "
                             f"{ {f: (STATE_SIZES[f],) for f in self.fields} }") from None
        out = raw * self._scale if self._identity else raw[self._take] * self._scale
        # Off the road the SCR server reports -1 for all 19 range finders at once (see
        # /work/shared/torcs-notes.md), so one reading tells; keep the sentinel unscaled.
        if self._has_track and raw[self._probe] < 0.0:
            out[self._track] = -1.0
        return out

    def mirror(self, angles: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """(perm, sign) arrays of ``torcs_lab.common.sensors.mirror_map`` for this vector."""
        perm, sign = mirror_map(self.names, angles)
        return np.asarray(perm, dtype=np.intp), np.asarray(sign, dtype=np.float32)

    def __repr__(self) -> str:
        return f"ObservationBuilder(mask={self.mask!r}, dim={self.dim})"
