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
          checkpoint: str = "") -> EvalResult:
    """Drive ``policy`` (observation vector -> action) on ``track`` for ``laps`` laps."""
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
    while steps < max_steps:
        action = policy(builder.build(obs))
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
    )


def evaluate_checkpoint(config: RunConfig, checkpoint: Path, tracks: list[str], laps: int, *,
                        device: str = "cpu", keep_going: bool = False, env: Any = None,
                        on_track_done: Callable[[EvalResult], None] | None = None
                        ) -> list[EvalResult]:
    """Load ``checkpoint`` and drive its deterministic policy on each of ``tracks``."""
    import torch

    from torcs_lab.training.trainer import load_agent, make_env, make_observation_builder

    torch.set_num_threads(1)
    agent = load_agent(checkpoint, device)
    builder = make_observation_builder(config)
    if env is None:
        env = make_env(config)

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
                          checkpoint=str(checkpoint))
            except retry_errors:
                # a crashed or hung torcs-bin: the drive is deterministic, so once more
                r = drive(env, policy, builder, track, laps, control_hz=config.control_hz,
                          keep_going=keep_going, seed=config.seed + i,
                          checkpoint=str(checkpoint))
            results.append(r)
            if on_track_done is not None:
                on_track_done(r)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    return results


def evaluation_figure(frame: Any, out: Path, metric: str = "distance_before_offroad_m",
                      title: str | None = None) -> Path:
    """Bar chart of ``metric`` per track, one bar per variant (mean over seeds/runs).

    ``frame``: rows of evaluations, oldest first, with at least ``run_id``, ``variant``,
    ``track`` and ``metric`` (``torcs_lab.db.evaluations_frame``); only each run's newest
    evaluation per track is used.
    """
    import plotnine as p9

    df = frame.groupby(["run_id", "track"], as_index=False).last()
    agg = df.groupby(["variant", "track"], as_index=False)[metric].mean()
    labels = {"distance_before_offroad_m": "distance before leaving the road (m)",
              "laps": "laps completed"}
    plot = (p9.ggplot(agg, p9.aes("track", metric, fill="variant"))
            + p9.geom_col(position="dodge")
            + p9.labs(x="track", y=labels.get(metric, metric), fill="variant",
                      title=title or "Deterministic evaluation")
            + p9.theme_bw()
            + p9.theme(axis_text_x=p9.element_text(rotation=30, ha="right"),
                       figure_size=(8, 4.5)))
    out.parent.mkdir(parents=True, exist_ok=True)
    plot.save(out, dpi=120, verbose=False)
    return out
