"""Track outlines: the main track's edges as TORCS itself builds them, for track maps.

The torcslab robot writes ``<cache>/tracks/<track>.json`` when it loads a track whose
outline is not there yet (``TORCS_LAB_OUTLINE_DIR``, set by the launcher): the left and
right edges of the road every ~2 m (``edges``: ``dist`` from the start line, ``left_x``,
``left_y``, ``right_x``, ``right_y``, ``z``; the last point closes the loop at ``dist`` =
``length``), the start line (``start_line``: ``left`` and ``right`` corners) and the
track's segments (``segments``: ``name``, ``type`` straight/left/right, ``start``,
``length``, ``radius``). Any race of ours writes it; :func:`track_outline` starts a race
for that alone (well under a second) when no race has loaded the track yet.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from torcs_lab.torcs import launcher, tracks
from torcs_lab.torcs.errors import TorcsError

OUTLINE_FORMAT = "torcs-lab-outline"
OUTLINE_VERSION = 1


def outline_path(track: str) -> Path:
    return launcher.outline_dir() / f"{track}.json"


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("format") != OUTLINE_FORMAT or data.get("version") != OUTLINE_VERSION:
        return None
    return data


def track_outline(track: str, *, timeout_s: float = 30.0) -> dict[str, Any]:
    """The outline of ``track`` (see the module docstring), written by the robot on first use.

    Raises ``tracks.UnknownTrackError`` for a track that is not installed and
    :class:`TorcsError` when TORCS does not produce it.
    """
    name = tracks.find_track(track).name
    path = outline_path(name)
    data = _read(path)
    if data is None:
        path.unlink(missing_ok=True)  # another format: the robot writes only missing files
        generate_outline(name, timeout_s=timeout_s)
        data = _read(path)
        if data is None:
            raise TorcsError(f"the robot did not write a readable outline of {name} at {path}")
    return data


def generate_outline(track: str, *, timeout_s: float = 30.0) -> Path:
    """Load ``track`` in TORCS once so that the robot writes its outline; the path."""
    path = outline_path(track)
    proc = launcher.TorcsProcess()
    try:
        # The robot writes the outline while loading the track, before it waits for a
        # client: no client is needed, the race is killed once the file is there.
        spec = launcher.RaceSpec(track=track, port=launcher.free_udp_port(),
                                 connect_ms=int(timeout_s * 1000), laps=1)
        proc.start(spec)
        deadline = time.monotonic() + timeout_s
        while not path.is_file():
            if not proc.alive():
                raise TorcsError(f"torcs-bin exited before writing the outline of {track}:\n"
                                 f"{proc.log_tail()}")
            if time.monotonic() > deadline:
                raise TorcsError(f"no outline of {track} after {timeout_s:.0f} s:\n"
                                 f"{proc.log_tail()}")
            time.sleep(0.01)
    finally:
        proc.close()
    return path
