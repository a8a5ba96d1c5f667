"""Telemetry of real drives: an agent's through the env, a built-in robot's through the
recorder; stored compactly in the database (SQLite and PostgreSQL)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from torcs_lab.db import open_engine
from torcs_lab.db import telemetry as T

pytestmark = pytest.mark.torcs


def on_road_share(tel: pd.DataFrame, o: dict) -> float:
    """Share of samples whose position lies within the road's width of the centre line."""
    e = o["edges"]
    cx = (np.asarray(e["left_x"]) + np.asarray(e["right_x"])) / 2
    cy = (np.asarray(e["left_y"]) + np.asarray(e["right_y"])) / 2
    xy = tel[["x", "y"]].to_numpy(np.float64)
    d = np.hypot(xy[:, None, 0] - cx[None, :], xy[:, None, 1] - cy[None, :]).min(axis=1)
    return float((d <= 0.5 * o["width"] + 1.0).mean())


def test_agent_drive_telemetry(scripted_drive: object) -> None:
    from torcs_lab.torcs.outline import track_outline

    r = scripted_drive
    tel = r.telemetry
    assert r.end == "laps_done" and r.record.laps == 1
    assert list(tel.columns) == list(T.COLUMNS)
    assert len(tel) == r.steps + 1  # one row per control step, and the state it ended in
    assert tel["lap"].iloc[-1] == 2  # just past the line
    assert tel["lap"].iloc[0] == 1 and T.laps_completed(tel) == 1
    assert tel["time_s"].is_monotonic_increasing
    assert tel["dist_raced_m"].iloc[0] == pytest.approx(-25.0, abs=0.1)
    assert tel["dist_raced_m"].iloc[-1] == pytest.approx(r.distance_m - 25.0, abs=5.0)
    assert tel["speed_kmh"].max() == pytest.approx(80.0, abs=5.0)
    assert tel["steer"].between(-1, 1).all() and tel["accel"].between(0, 1).all()
    assert (tel["track_pos"].abs() <= 1.0).all()
    assert tel["gear"].max() >= 2
    # positions are on the track's map
    o = track_outline("g-track-1")
    assert on_road_share(tel.iloc[::25], o) == 1.0


def test_builtin_robot_recorded_without_changing_its_race(berniw_g2: object) -> None:
    from torcs_lab.torcs.outline import track_outline
    from torcs_lab.training.baseline import run_baseline

    alone = run_baseline("berniw", "g-track-2", 2, "car1-trb1")
    rec = berniw_g2
    # the recorder leaves before the start: the same race to the millisecond
    assert rec.lap_times_s == alone.lap_times_s
    assert rec.total_s == alone.total_s and rec.best_lap_s == alone.best_lap_s
    tel = rec.telemetry
    assert list(tel.columns) == list(T.COLUMNS)
    # one row per robot tick (~0.021 s) from the green light to the end of lap 2
    assert len(tel) == pytest.approx(sum(rec.lap_times_s) / 0.0212, rel=0.03)
    assert tel["lap"].max() >= 2 and T.laps_completed(tel) == 2
    lap1 = tel[tel["lap"] == 1]
    assert lap1["lap_time_s"].max() == pytest.approx(rec.lap_times_s[0], abs=0.05)
    assert tel["speed_kmh"].max() == pytest.approx(rec.extra["top_speed_kmh"] * 3.6, rel=0.02)
    assert tel["brake"].max() > 0.3 and tel["accel"].max() == pytest.approx(1.0, abs=0.1)
    assert on_road_share(tel.iloc[::25], track_outline("g-track-2")) > 0.99


def test_storage_is_compact_and_exact(berniw_g2: object, db_url: str) -> None:
    engine = open_engine(db_url)
    from torcs_lab.db import record_baseline

    r = berniw_g2
    bid = record_baseline(engine, driver="berniw", track=r.track, car=r.car, laps=r.laps,
                          lap_times_s=r.lap_times_s)
    tid = T.store_telemetry(engine, r.telemetry, driver="berniw", track=r.track, car=r.car,
                            hz=50.0, baseline_id=bid)
    info = T.find_telemetry(engine, track="g-track-2", driver="berniw", car="car1-trb1",
                            min_laps=2)
    assert info is not None and info.id == tid and info.baseline_id == bid
    assert info.samples == len(r.telemetry) and info.laps == 2
    assert T.find_telemetry(engine, track="g-track-2", driver="berniw", min_laps=3) is None
    assert T.find_telemetry(engine, track="g-track-1", driver="berniw") is None
    _, back = T.load_telemetry(engine, tid)
    orig = T.normalise(r.telemetry)
    assert list(back.columns) == list(orig.columns)
    assert (back.dtypes == orig.dtypes).all()
    for c, scale in T.SCALES.items():  # exact to the fixed-point step
        assert np.abs(back[c].to_numpy(np.float64) - orig[c].to_numpy(np.float64)).max() \
            <= 0.5 / scale + 1e-3 * np.abs(orig[c].to_numpy(np.float64)).max() * 1e-3
    assert (back["lap"] == orig["lap"]).all() and (back["gear"] == orig["gear"]).all()
    ((_, _, _, samples, laps, size),) = T.telemetry_sizes(engine)
    assert samples == len(r.telemetry) and laps == 2
    assert size / samples < 14  # bytes a sample: a lap at 50 Hz is ~30 KB
    # deleting the baseline deletes its telemetry
    from sqlalchemy import delete

    from torcs_lab.db.models import Baseline
    with engine.begin() as conn:
        conn.execute(delete(Baseline).where(Baseline.id == bid))
    assert T.telemetry_sizes(engine) == []


def test_ten_lap_baseline_stays_small(torcs_robot: None) -> None:
    from torcs_lab.training.baseline import run_baseline

    r = run_baseline("inferno", "g-track-1", 10, "car1-trb1", record=True)
    assert r.laps == 10 and T.laps_completed(r.telemetry) == 10
    blob = T.encode(r.telemetry)
    assert len(blob) < 300_000, len(blob)


def test_missing_columns_are_refused() -> None:
    with pytest.raises(T.TelemetryError, match="lacks the columns"):
        T.normalise(pd.DataFrame({"time_s": [0.0], "lap_time_s": [0.0]}))
    with pytest.raises(T.TelemetryError, match="not a readable Parquet"):
        T.decode(b"not parquet")


def test_lap_numbers_from_the_lap_clock() -> None:
    t = np.array([0.02, 1.0, 59.0, 0.01, 1.0, 53.0, 0.02])
    assert T.lap_numbers(t).tolist() == [1, 1, 1, 2, 2, 2, 3]
