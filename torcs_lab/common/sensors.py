"""The sensors TORCS reports and which of them an agent sees: one home for both.

The SCR state message carries the groups of ``STATE_FIELDS`` (sizes in
``STATE_SIZES``); the robot, the client and the observation builder all read these
names. An agent's observation vector keeps some of ``OBSERVATION_FIELDS`` (in this
order) chosen by a mask (paper section 4.3)::

    all     every observation field, all 19 range finders          29 inputs
    even    range finders 0, 2, ..., 18, no wheelSpinVel           16 inputs
    odd     range finders 1, 3, ..., 17, no wheelSpinVel           15 inputs
    custom  the fields and range-finder indices given
"""

from __future__ import annotations

from collections.abc import Sequence

STATE_FIELDS: tuple[str, ...] = (
    "angle", "curLapTime", "damage", "distFromStart", "distRaced", "fuel", "gear",
    "lastLapTime", "opponents", "racePos", "rpm", "speedX", "speedY", "speedZ", "track",
    "trackPos", "wheelSpinVel", "z", "focus",
)
"""The groups of the SCR state message, in the order the server sends them."""

N_RANGE_FINDERS = 19
N_WHEELS = 4
STATE_SIZES: dict[str, int] = {name: 1 for name in STATE_FIELDS} | {
    "opponents": 36, "track": N_RANGE_FINDERS, "wheelSpinVel": N_WHEELS, "focus": 5,
}
DEFAULT_ANGLES: tuple[float, ...] = tuple(float(a) for a in range(-90, 91, 10))
"""Range-finder angles in degrees (SCR default: -90..90 in steps of 10; 9 is straight ahead)."""

OBSERVATION_FIELDS: tuple[str, ...] = (
    "angle", "track", "trackPos", "speedX", "speedY", "speedZ", "wheelSpinVel", "rpm",
)
"""The state fields an observation vector may contain, in the order it keeps them."""

MASKS: tuple[str, ...] = ("all", "even", "odd", "custom")


def select_sensors(mask: str, fields: Sequence[str] | None = None,
                   track_indices: Sequence[int] | None = None) -> tuple[list[str], list[int]]:
    """(kept fields in ``OBSERVATION_FIELDS`` order, kept range-finder indices) of a mask.

    Raises ``ValueError`` naming the ``sensors.*`` key at fault and what is allowed.
    """
    if mask not in MASKS:
        raise ValueError(f"sensors.mask = {mask!r}; allowed: {', '.join(MASKS)}")
    if mask != "custom" and (fields is not None or track_indices is not None):
        raise ValueError("sensors.fields / sensors.track_indices are only for mask = 'custom'")
    if mask == "all":
        return list(OBSERVATION_FIELDS), list(range(N_RANGE_FINDERS))
    if mask in ("even", "odd"):
        keep = [f for f in OBSERVATION_FIELDS if f != "wheelSpinVel"]
        return keep, list(range(0 if mask == "even" else 1, N_RANGE_FINDERS, 2))
    if not fields:
        raise ValueError("sensors.mask = 'custom' needs sensors.fields "
                         f"(any of: {', '.join(OBSERVATION_FIELDS)})")
    bad = [f for f in fields if f not in OBSERVATION_FIELDS]
    if bad:
        raise ValueError(f"sensors.fields: unknown {bad}; allowed: {', '.join(OBSERVATION_FIELDS)}")
    if len(set(fields)) != len(fields):
        raise ValueError(f"sensors.fields = {list(fields)}: duplicate entries")
    keep = [f for f in OBSERVATION_FIELDS if f in fields]
    if "track" not in keep:
        if track_indices is not None:
            raise ValueError("sensors.track_indices given but 'track' is not in sensors.fields")
        return keep, []
    idx = list(range(N_RANGE_FINDERS)) if track_indices is None else [int(i) for i in track_indices]
    if not idx:
        raise ValueError("sensors.track_indices is empty; drop 'track' from fields instead")
    if any(not 0 <= i < N_RANGE_FINDERS for i in idx):
        raise ValueError(f"sensors.track_indices = {idx}: each must be in 0..{N_RANGE_FINDERS - 1}")
    if len(set(idx)) != len(idx):
        raise ValueError(f"sensors.track_indices = {idx}: duplicate entries")
    return keep, idx


def observation_dim(mask: str, fields: Sequence[str] | None = None,
                    track_indices: Sequence[int] | None = None) -> int:
    """Length of the observation vector of a mask (29, 16, 15 for all, even, odd)."""
    keep, idx = select_sensors(mask, fields, track_indices)
    return sum(len(idx) if f == "track" else STATE_SIZES[f] for f in keep)


def observation_names(mask: str, fields: Sequence[str] | None = None,
                      track_indices: Sequence[int] | None = None) -> list[str]:
    """The name of each dimension of a mask's observation vector, in order:
    ``angle``, ``track[i]``, ``trackPos``, ..., ``wheelSpinVel[j]``, ``rpm``."""
    keep, idx = select_sensors(mask, fields, track_indices)
    names: list[str] = []
    for f in keep:
        if f == "track":
            names += [f"track[{i}]" for i in idx]
        else:
            n = STATE_SIZES[f]
            names += [f] if n == 1 else [f"{f}[{j}]" for j in range(n)]
    return names


_MIRRORED_SIGN = ("angle", "trackPos", "speedY")
_MIRRORED_WHEEL = {0: 1, 1: 0, 2: 3, 3: 2}  # SCR's wheel order: the two front, the two rear


def mirror_map(names: Sequence[str], angles: Sequence[float]) -> tuple[list[int], list[float]]:
    """(perm, sign) such that ``sign[i] * x[perm[i]]`` is dimension ``i`` of the
    observation of the same moment driven mirror-wise, left and right swapped: the angle
    to the track axis, the lateral position and the lateral speed change sign, the range
    finder at angle a reads what the one at -a read (``angles``: the 19 angles sent to
    SCR), the left and right wheels swap; forward and vertical speed and rpm stay.
    Raises ValueError when a kept range finder's mirror image is not kept."""
    index = {name: i for i, name in enumerate(names)}
    perm, sign = list(range(len(names))), [1.0] * len(names)
    for i, name in enumerate(names):
        if name in _MIRRORED_SIGN:
            sign[i] = -1.0
        elif name.startswith("track["):
            k = int(name[len("track["):-1])
            partner = next((f"track[{j}]" for j, a in enumerate(angles)
                            if abs(a + angles[k]) < 1e-6), None)
            if partner not in index:
                raise ValueError(
                    f"mirror_replay: the range finder {k} (at {angles[k]} deg) has no mirror "
                    f"image among the kept ones (one at {-angles[k]} deg); sensors.mask, "
                    "track_indices and angles must be left-right symmetric")
            perm[i] = index[partner]
        elif name.startswith("wheelSpinVel["):
            wheel = _MIRRORED_WHEEL[int(name[len("wheelSpinVel["):-1])]
            perm[i] = index[f"wheelSpinVel[{wheel}]"]
    return perm, sign
