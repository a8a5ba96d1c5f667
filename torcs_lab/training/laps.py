"""Drives with telemetry for ``torcs-lab lap``: an agent's, a run's, a built-in robot's.

Each function returns a :class:`LapSource`: who drove, in which car, the telemetry table
(``torcs_lab.db.telemetry.COLUMNS``) and where it came from (stored in the database, or
driven now). Stored telemetry is used when it covers the lap asked for; otherwise the
drive happens now: agents drive deterministically and *keep going* after leaving the road
(the figure marks where), built-in robots race ``lap + 1`` laps with the recorder, and
that race is stored (baseline row + telemetry) for next time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torcs_lab.common.config import RunConfig

AGENT_LAP_LIMIT = 5
"""Most laps an agent is driven for one figure (the lap asked for must be within it)."""


@dataclass
class LapSource:
    label: str
    car: str
    telemetry: Any  # pandas DataFrame
    source: str  # e.g. "stored (telemetry 12, evaluation 40)" or "driven now"
    hz: float


def store_drive_telemetry(engine: Any, result: Any, *, driver: str, car: str, hz: float,
                          evaluation_id: int | None = None) -> int | None:
    """Store an ``EvalResult``'s telemetry (if it has any); the telemetry row's id."""
    if result.telemetry is None or len(result.telemetry) == 0:
        return None
    from torcs_lab.db.telemetry import store_telemetry

    return store_telemetry(engine, result.telemetry, driver=driver, track=result.record.track,
                           car=car, hz=hz, evaluation_id=evaluation_id)


def agent_file_lap(path: Path, track: str, lap: int) -> LapSource:
    """Drive the agent file ``path`` (``training.agent_file``) on ``track`` for ``lap`` laps."""
    from torcs_lab.training.agent_file import load_driver
    from torcs_lab.training.evaluate import drive

    driver = load_driver(path)
    meta = driver.meta
    env = meta.env(track)
    try:
        r = drive(env, driver.act, driver.builder, track, lap, control_hz=meta.control_hz,
                  keep_going=True, record=True)
    finally:
        env.close()
    return LapSource(Path(path).stem, meta.car, r.telemetry, f"{path}, driven now",
                     meta.control_hz)


def run_lap(engine: Any, run: str, track: str, lap: int, *, checkpoint: str = "latest",
            fresh: bool = False, device: str = "cpu", run_uid: str | None = None) -> LapSource:
    """A run's lap ``lap`` on ``track``: its newest stored telemetry there that completed
    the lap (from ``evaluate``), else its ``checkpoint`` (checked to be the run's: uid
    ``run_uid`` and config hash) driven now (not stored: ``evaluate`` stores drives)."""
    from torcs_lab import db as dbapi
    from torcs_lab.db.telemetry import find_telemetry, load_telemetry

    info = dbapi.get_run(engine, run)
    config: RunConfig = info.config
    if not fresh:
        found = find_telemetry(engine, track=track, run_id=info.id, car=config.car,
                               min_laps=lap)
        if found is not None:
            _, frame = load_telemetry(engine, found.id)
            return LapSource(info.name, found.car, frame,
                             f"stored (telemetry {found.id}, evaluation {found.evaluation_id})",
                             found.hz)
    from torcs_lab.training.evaluate import evaluate_checkpoint, run_checkpoint

    path = run_checkpoint(info.checkpoint_dir, checkpoint, run_uid=run_uid,
                          config_hash=info.config_hash, run_name=info.name)
    (r,) = evaluate_checkpoint(config, path, [track], lap, device=device, keep_going=True,
                               record=True, run_uid=run_uid, config_hash=info.config_hash,
                               run_name=info.name)
    return LapSource(info.name, config.car, r.telemetry, f"{path.name}, driven now",
                     config.control_hz)


def robot_lap(engine: Any, module: str, track: str, lap: int, car: str) -> LapSource:
    """Built-in robot ``module``'s lap ``lap`` on ``track`` in ``car``: stored, or raced now
    (``lap + 1`` laps, recorded) and stored as a baseline with its telemetry."""
    from torcs_lab import db as dbapi
    from torcs_lab.common.control import ROBOT_HZ
    from torcs_lab.db.telemetry import find_telemetry, load_telemetry, store_telemetry
    from torcs_lab.training.baseline import run_baseline

    found = find_telemetry(engine, track=track, driver=module, car=car, min_laps=lap)
    if found is not None:
        _, frame = load_telemetry(engine, found.id)
        return LapSource(module, car, frame,
                         f"stored (telemetry {found.id}, baseline {found.baseline_id})",
                         found.hz)
    r = run_baseline(module, track, lap + 1, car, record=True)
    bid = dbapi.record_baseline(engine, driver=module, track=r.track, car=r.car, laps=r.laps,
                                lap_times_s=r.lap_times_s, best_lap_s=r.best_lap_s)
    tid = store_telemetry(engine, r.telemetry, driver=module, track=r.track, car=r.car,
                          hz=ROBOT_HZ, baseline_id=bid)
    return LapSource(module, r.car, r.telemetry,
                     f"raced now, stored (baseline {bid}, telemetry {tid})", ROBOT_HZ)
