"""The best built-in robot's lap on a track, in a given car: the yardstick for lap times.

Without a results database (``torcs-lab drive``) the built-in robots are raced on demand
(2 laps each; a race takes a second or two in console mode) and their best laps kept in
``$TORCS_LAB_CACHE/yardsticks.json`` keyed by track, car, robot and laps, so the next
drive on that track asks nothing of TORCS.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from torcs_lab.paths import cache_dir

YARDSTICK_ROBOTS = ("berniw", "inferno")
YARDSTICK_LAPS = 2


def _cache_file() -> Path:
    return cache_dir() / "yardsticks.json"


def _read() -> dict[str, float | None]:
    try:
        return json.loads(_cache_file().read_text())
    except (OSError, ValueError):
        return {}


def _write(data: dict[str, float | None]) -> None:
    path = _cache_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
    os.replace(tmp, path)


def best_builtin_lap(track: str, car: str, robots: tuple[str, ...] = YARDSTICK_ROBOTS,
                     laps: int = YARDSTICK_LAPS) -> tuple[str, float] | None:
    """(robot, best lap s) of the fastest of ``robots`` on ``track`` in ``car``; None when
    none of them completes a lap there."""
    from torcs_lab.training.baseline import BaselineError, run_baseline

    cache = _read()
    best: tuple[str, float] | None = None
    changed = False
    for robot in robots:
        key = f"{track}|{car}|{robot}|{laps}"
        if key not in cache:
            try:
                cache[key] = run_baseline(robot, track, laps=laps, car=car).best_lap_s
            except BaselineError:
                cache[key] = None
            changed = True
        lap = cache[key]
        if lap is not None and (best is None or lap < best[1]):
            best = (robot, float(lap))
    if changed:
        _write(cache)
    return best
