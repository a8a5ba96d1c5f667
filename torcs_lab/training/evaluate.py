"""Deterministic evaluation of a trained policy on (held-out) tracks.

The actor drives without exploration noise, one track at a time, for ``laps``
laps or until it ends the drive:

- ``off_road``: ``|trackPos| > 1`` (unless ``keep_going``: then off-road
  excursions are counted and the drive goes on);
- ``turned``: heading more than 90 degrees from the track axis (turned around);
- ``stalled``: less than ``STALL_M`` metres raced in ``STALL_S`` seconds;
- ``time_cap``: ``laps * (84.5 + length/10)`` simulated seconds, the race
  engine's own per-lap limit for robots;
- ``race_end``: the race engine ended the car's race (e.g. damage, fuel).

Each drive gives an ``EvaluationRecord``: laps completed, distance raced before
the first off-road moment, lap times, off-road count and damage.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EvaluationRecord

STALL_S = 10.0
STALL_M = 2.0
TURNED_RAD = math.pi / 2
DEFAULT_LAP_CAP_S = 300.0


@dataclass(frozen=True)
class EvalResult:
    """One evaluation drive: the record the database stores, plus why and how far it went."""

    record: EvaluationRecord
    end: str  # laps_done, off_road, turned, stalled, time_cap, race_end, ...
    distance_m: float
    steps: int
    sim_time_s: float
    telemetry: Any = None
    """The drive's samples (pandas, ``torcs_lab.db.telemetry.COLUMNS``) when recorded."""


def lap_time_cap_s(track: str) -> float:
    """The race engine's per-lap limit for robot cars: 84.5 s + track length / 10."""
    try:
        from torcs_lab.torcs.tracks import find_track

        length = getattr(find_track(track), "length_m", None)
    except Exception:  # noqa: BLE001 - only a cap: fall back to a generous constant
        length = None
    return 84.5 + float(length) / 10.0 if length else DEFAULT_LAP_CAP_S


def drive(env: Any, policy: Callable[[Any], Any], builder: Any, track: str, laps: int, *,
          control_hz: float, keep_going: bool = False, seed: int = 0,
          checkpoint: str = "", record: bool = False) -> EvalResult:
    """Drive ``policy`` (observation vector -> action) on ``track`` for ``laps`` laps.

    ``record``: keep the drive's telemetry (``EvalResult.telemetry``; positions need the
    robot's ``pose`` extension, see ``torcs_lab.torcs.telemetry``).
    """
    recorder = None
    if record:
        from torcs_lab.torcs.telemetry import DriveRecorder

        recorder = DriveRecorder(env)
    obs, info = env.reset(seed=seed, options={"track": track})
    # distRaced starts negative (the grid is behind the start line): distances count from here
    start = float(obs["distRaced"][0])
    max_steps = int(math.ceil(laps * lap_time_cap_s(track) * control_hz))
    stall_window: deque[float] = deque(maxlen=int(STALL_S * control_hz) + 1)
    offroad = False
    offroad_count = 0
    before_offroad: float | None = None
    last_on_road_dist = 0.0
    end = "time_cap"
    steps = 0
    env_done = False
    action: Any = None
    while steps < max_steps:
        action = policy(builder.build(obs))
        if recorder is not None:
            recorder.add(obs, action, info)
        obs, _, env_done, _, info = env.step(action)
        steps += 1
        dist = float(obs["distRaced"][0]) - start
        pos = float(obs["trackPos"][0])
        lap_times = list(info.get("lap_times") or [])
        if len(lap_times) >= laps:
            end = "laps_done"
            break
        if abs(pos) > 1.0:
            if not offroad:
                offroad_count += 1
                if before_offroad is None:
                    before_offroad = last_on_road_dist
            offroad = True
            if not keep_going:
                end = "off_road"
                break
        else:
            offroad = False
            last_on_road_dist = dist
        if abs(float(obs["angle"][0])) > TURNED_RAD:
            end = "turned"
            break
        stall_window.append(dist)
        if len(stall_window) == stall_window.maxlen and dist - stall_window[0] < STALL_M:
            end = "stalled"
            break
        if env_done:
            end = str(info.get("termination") or "race_end")
            break
    if recorder is not None and steps > 0 and end != "race_end" and not env_done:
        # the state the drive ended in (e.g. just past the line: the lap is complete)
        recorder.add(obs, action, info)
    distance = float(info.get("distance_raced", obs["distRaced"][0])) - start
    lap_times = [float(t) for t in (info.get("lap_times") or [])]
    record = EvaluationRecord(
        checkpoint=checkpoint,
        track=track,
        laps=len(lap_times),
        distance_before_offroad_m=distance if before_offroad is None else before_offroad,
        lap_times_s=lap_times,
        offroad_count=offroad_count,
        damage=float(info.get("damage", obs["damage"][0])),
    )
    return EvalResult(
        record=record,
        end=end,
        distance_m=distance,
        steps=steps,
        sim_time_s=float(info.get("sim_time", steps / control_hz)),
        telemetry=None if recorder is None else recorder.frame(),
    )


def run_checkpoint(checkpoint_dir: Path | None, which: str, *, run_uid: str | None,
                   config_hash: str | None, run_name: str | None = None) -> Path:
    """The agent file ``which`` (latest, best, previous or a path) of a run, checked to be
    that run's before anything is driven: the run's uid and config hash recorded with it,
    and its size and SHA-256. Raises ``CheckpointError`` with one line naming the file and
    the way out (another checkpoint of the run)."""
    from torcs_lab.training import checkpoints as ckpt

    path = ckpt.resolve_checkpoint(checkpoint_dir, which)
    try:
        verify_checkpoint(path, run_uid=run_uid, config_hash=config_hash, run_name=run_name)
    except ckpt.CheckpointDamaged as e:
        raise ckpt.CheckpointDamaged(f"{e}; {ckpt.damaged_hint(path, which)}") from None
    return path


def verify_checkpoint(path: Path, *, run_uid: str | None, config_hash: str | None,
                      run_name: str | None = None, device: str = "cpu") -> Any:
    """Load the agent file ``path`` once it is checked against the run (see
    ``checkpoints.load_agent_checked``); the agent."""
    from torcs_lab.training import checkpoints as ckpt
    from torcs_lab.training.parts import load_agent

    return ckpt.load_agent_checked(path, run_uid=run_uid, config_hash=config_hash,
                                   run_name=run_name, loader=load_agent, device=device)


def evaluate_checkpoint(config: RunConfig, checkpoint: Path, tracks: list[str], laps: int, *,
                        device: str = "cpu", keep_going: bool = False, env: Any = None,
                        on_track_done: Callable[[EvalResult], None] | None = None,
                        run_uid: str | None = None, config_hash: str | None = None,
                        run_name: str | None = None, record: bool = False,
                        agent: Any = None) -> list[EvalResult]:
    """Load ``checkpoint`` and drive its deterministic policy on each of ``tracks``.

    ``record``: keep each drive's telemetry (``EvalResult.telemetry``). ``agent``: an
    agent already loaded (and checked) from ``checkpoint``; it is not loaded again.

    The checkpoint is checked first (``verify_checkpoint``): one of another run
    (``run_uid``) or written with another config (``config_hash``, default: that of
    ``config``) is refused. A run with ``speed_limit_kmh`` drives under the limit the
    checkpoint was last trained under (``checkpoints.trained_speed_limit``)."""
    import torch

    from torcs_lab.training.parts import make_env, make_observation_builder

    torch.set_num_threads(1)
    if agent is None:
        agent = verify_checkpoint(checkpoint, run_uid=run_uid,
                                  config_hash=config_hash or config.config_hash(),
                                  run_name=run_name, device=device)
    builder = make_observation_builder(config)
    if env is None:
        env = make_env(config)
    if config.speed_limit_kmh is not None:  # the limit the checkpoint was trained under
        from torcs_lab.training.checkpoints import trained_speed_limit

        env.speed_limit_kmh = trained_speed_limit(config, getattr(agent, "meta", None))

    def policy(x: Any) -> Any:
        return agent.act(x, explore=False)

    from torcs_lab.torcs.errors import TorcsCrashed, TorcsTimeout

    retry_errors = (TorcsCrashed, TorcsTimeout)

    results = []
    try:
        for i, track in enumerate(tracks):
            try:
                r = drive(env, policy, builder, track, laps, control_hz=config.control_hz,
                          keep_going=keep_going, seed=config.seed + i,
                          checkpoint=str(checkpoint), record=record)
            except retry_errors:
                # a crashed or hung torcs-bin: the drive is deterministic, so once more
                r = drive(env, policy, builder, track, laps, control_hz=config.control_hz,
                          keep_going=keep_going, seed=config.seed + i,
                          checkpoint=str(checkpoint), record=record)
            results.append(r)
            if on_track_done is not None:
                on_track_done(r)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    return results


def evaluation_plot(frame: Any, metric: str = "distance_before_offroad_m",
                    title: str | None = None) -> Any:
    """Bar chart of ``metric`` per track, one bar per variant (mean over seeds/runs).

    ``frame``: rows of evaluations, oldest first, with at least ``run_id``, ``variant``,
    ``track`` and ``metric`` (``torcs_lab.db.evaluations_frame``); only each run's newest
    evaluation per track is used.
    """
    import plotnine as p9

    df = frame.groupby(["run_id", "track"], as_index=False).last()
    agg = df.groupby(["variant", "track"], as_index=False)[metric].mean()
    # A car that never moved can have rolled back a few millimetres: that is 0 m, not a
    # bar below zero; and the axis keeps a readable range when every bar is (near) zero.
    agg[metric] = agg[metric].clip(lower=0.0)
    labels = {"distance_before_offroad_m": "distance before leaving the road (m)",
              "laps": "laps completed"}
    floor = 100.0 if metric == "distance_before_offroad_m" else 1.0
    return (p9.ggplot(agg, p9.aes("track", metric, fill="variant"))
            + p9.geom_col(position="dodge")
            + p9.expand_limits(y=(0.0, floor))
            + p9.labs(x="track", y=labels.get(metric, metric), fill="variant",
                      title=title or "Deterministic evaluation")
            + p9.theme_bw()
            + p9.theme(axis_text_x=p9.element_text(rotation=30, ha="right"),
                       figure_size=(8, 4.5)))


def evaluation_figure(frame: Any, out: Path, metric: str = "distance_before_offroad_m",
                      title: str | None = None) -> Path:
    """:func:`evaluation_plot` saved as ``out``."""
    plot = evaluation_plot(frame, metric, title)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot.save(out, dpi=120, verbose=False)
    return out
