"""Track outlines written by the robot (real TORCS): they match the track, once per track."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from torcs_lab.torcs import launcher, outline, tracks

pytestmark = pytest.mark.torcs


@pytest.fixture()
def outline_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "tracks"
    monkeypatch.setattr(launcher, "outline_dir", lambda: d)
    return d


def centre_length(o: dict) -> float:
    e = o["edges"]
    cx = (np.asarray(e["left_x"]) + np.asarray(e["right_x"])) / 2
    cy = (np.asarray(e["left_y"]) + np.asarray(e["right_y"])) / 2
    return float(np.hypot(np.diff(cx), np.diff(cy)).sum())


@pytest.mark.parametrize("track", ["g-track-2", "e-track-3", "aalborg", "a-speedway",
                                   "dirt-1", "forza", "alpine-1"])
def test_outline_matches_the_track(torcs_robot: None, outline_dir: Path, track: str) -> None:
    o = outline.track_outline(track)
    assert (outline_dir / f"{track}.json").is_file()
    assert o["track"] == track and o["format"] == outline.OUTLINE_FORMAT
    e = o["edges"]
    n = len(e["dist"])
    assert all(len(v) == n for v in e.values())
    # the centre line's length is the track's length (TORCS's own) within 1 %
    assert centre_length(o) == pytest.approx(o["length"], rel=0.01)
    # points about every 2 m, the loop closed, the width the track's
    step = np.diff(np.asarray(e["dist"]))
    assert step.max() <= 2.0 + 1e-6 and step.min() > 0
    assert e["left_x"][0] == pytest.approx(e["left_x"][-1], abs=0.01)
    assert e["right_y"][0] == pytest.approx(e["right_y"][-1], abs=0.01)
    width = np.hypot(np.asarray(e["left_x"]) - e["right_x"],
                     np.asarray(e["left_y"]) - e["right_y"])
    assert np.median(width) == pytest.approx(o["width"], rel=0.05)
    # the start line is the first outline step; segments cover the lap in order
    assert o["start_line"]["left"] == pytest.approx([e["left_x"][0], e["left_y"][0]], abs=0.01)
    starts = [s["start"] for s in o["segments"]]
    assert starts == sorted(starts) and starts[0] == 0.0
    last = o["segments"][-1]
    assert last["start"] + last["length"] == pytest.approx(o["length"], abs=0.5)
    assert {s["type"] for s in o["segments"]} <= {"straight", "left", "right"}


def test_outline_matches_the_track_file_length(torcs_robot: None, outline_dir: Path) -> None:
    # g-track-2's XML length (tracks.py: straights + arc x mean radius) is exact
    o = outline.track_outline("g-track-2")
    assert centre_length(o) == pytest.approx(tracks.find_track("g-track-2").length_m, rel=0.01)


def test_outline_written_once_by_any_race(torcs_robot: None, outline_dir: Path) -> None:
    from torcs_lab.torcs.env import TorcsEnv

    path = outline_dir / "g-track-1.json"
    assert not path.exists()
    env = TorcsEnv("g-track-1")
    try:
        env.reset()  # a training episode writes it as a side effect
        assert path.is_file()
        before = path.stat().st_mtime_ns
        env.reset()
    finally:
        env.close()
    assert path.stat().st_mtime_ns == before  # once per track
    assert json.loads(path.read_text())["version"] == outline.OUTLINE_VERSION


def test_outline_of_an_older_format_is_rewritten(torcs_robot: None, outline_dir: Path) -> None:
    outline_dir.mkdir(parents=True)
    (outline_dir / "g-track-1.json").write_text('{"format": "torcs-lab-outline", "version": 0}')
    o = outline.track_outline("g-track-1")
    assert o["version"] == outline.OUTLINE_VERSION


def test_unknown_track(outline_dir: Path) -> None:
    with pytest.raises(tracks.UnknownTrackError):
        outline.track_outline("no-such-track")
