"""The lap figure and the animation from real drives (real TORCS): files exist, their sizes
are sane, the frame count is right, a lap renders in well under a minute."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from torcs_lab.plots import animation
from torcs_lab.plots.lap import corners, driver_lap, lap_delta, write_lap_figure

pytestmark = pytest.mark.torcs


@pytest.fixture(scope="module")
def laps(fast_drive: object, berniw_g2: object) -> tuple:
    from torcs_lab.torcs.outline import track_outline

    o = track_outline("g-track-2")
    agent = driver_lap(fast_drive.telemetry, 1, o["length"], "scripted")
    other = driver_lap(berniw_g2.telemetry, 1, o["length"], "berniw")
    return o, agent, other


def test_lap_cut_from_the_drive(laps: tuple, fast_drive: object, berniw_g2: object) -> None:
    o, agent, other = laps
    assert other.complete and other.lap_time_s == pytest.approx(berniw_g2.lap_times_s[0],
                                                                abs=0.03)
    assert agent.complete == (fast_drive.record.laps >= 1)
    assert agent.samples["d"].iloc[0] == pytest.approx(-25.0, abs=0.5)
    assert agent.distance_m == pytest.approx(o["length"], abs=10.0)
    # the scripted driver at 129 km/h leaves the road (keep going): marked where
    assert len(agent.offroad) == fast_drive.record.offroad_count > 0
    # (evaluations count distance from the grid, 25 m behind the start line)
    assert agent.offroad["start_d"].iloc[0] == pytest.approx(
        fast_drive.record.distance_before_offroad_m - 25.0, abs=5.0)
    assert other.offroad.empty
    delta = lap_delta(agent, other)
    assert delta["d"].is_monotonic_increasing and len(delta) > 1000
    # 129 km/h flat out against berniw: behind from the start, by the lap-time difference
    assert delta["delta_s"].iloc[-1] == pytest.approx(agent.lap_time_s - other.lap_time_s,
                                                      abs=0.5)
    assert list(corners(o)["name"][:3]) == ["T1", "T2", "T3"]


@pytest.mark.parametrize("suffix", [".png", ".pdf"])
def test_lap_figure_renders(laps: tuple, tmp_path: Path, suffix: str) -> None:
    o, agent, other = laps
    out = tmp_path / f"lap{suffix}"
    t0 = time.perf_counter()
    write_lap_figure(o, agent, other, out)
    assert time.perf_counter() - t0 < 60
    assert 30_000 < out.stat().st_size < 5_000_000
    if suffix == ".png":
        import imageio.v3 as iio

        img = iio.imread(out)
        assert img.shape[0] > img.shape[1] > 1000  # portrait: the map above the channels
        assert img[..., :3].std() > 20  # not blank


def test_lap_figure_single_driver_and_unfinished_lap(laps: tuple, tmp_path: Path) -> None:
    o, agent, _ = laps
    short = driver_lap(agent.samples[agent.samples["d"] < 800].drop(columns=["d", "t"]), 1,
                       o["length"], "short")
    assert not short.complete and "did not finish" in short.describe()
    out = write_lap_figure(o, short, None, tmp_path / "one.png")
    assert out.stat().st_size > 30_000


@pytest.mark.parametrize(("suffix", "speedup"), [(".mp4", 8.0), (".gif", 16.0)])
def test_animation_renders(laps: tuple, tmp_path: Path, suffix: str, speedup: float) -> None:
    import imageio.v2 as imageio

    o, agent, other = laps
    out = tmp_path / f"lap{suffix}"
    info = animation.animate_lap(o, agent, other, out, speedup=speedup)
    assert info.wall_s < 60
    expected = animation.frame_count(agent, other, info.fps, speedup)
    assert info.frames == expected
    # the longer lap (the scripted driver's) at the speed-up, plus a second held at the end
    span = max(agent.lap_time_s, other.lap_time_s)
    assert expected == int(np.floor(span * info.fps / speedup)) + 1 + int(info.fps)
    with imageio.get_reader(out) as r:
        frames = [f for f in r]
    assert len(frames) == expected
    h, w = frames[0].shape[:2]
    assert (w, h) == ((960, 720) if suffix == ".mp4" else (640, 480))
    assert not np.array_equal(frames[0], frames[len(frames) // 2])  # something moves
    assert 20_000 < out.stat().st_size < 10_000_000


def test_animation_refuses_other_formats(laps: tuple, tmp_path: Path) -> None:
    o, agent, other = laps
    with pytest.raises(ValueError, match="mp4 or .gif"):
        animation.animate_lap(o, agent, other, tmp_path / "lap.avi")
