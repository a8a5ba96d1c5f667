"""Small things a new user saw: '-0' m in tables, an evaluation figure filled by a bar of a
car that did not move, the packaging metadata."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pandas as pd

from torcs_lab.cli.options import metres
from torcs_lab.training.evaluate import evaluation_plot


def test_no_minus_zero_metres() -> None:
    assert metres(-0.0075) == "0"
    assert metres(-0.4) == "0" and metres(0.4) == "0"
    assert metres(1234.6) == "1,235" and metres(-3.0) == "-3"
    assert metres(1234.6, ".0f") == "1235"


def test_evaluation_figure_of_a_car_that_did_not_move() -> None:
    frame = pd.DataFrame({"run_id": [1, 1], "variant": ["v", "v"],
                          "track": ["g-track-2", "e-track-3"],
                          "distance_before_offroad_m": [-0.0075, 0.0], "laps": [0, 0]})
    plot = evaluation_plot(frame)
    assert plot.data["distance_before_offroad_m"].min() == 0.0  # no bar below zero
    lo, hi = plot.draw().axes[0].get_ylim()
    assert -10.0 < lo <= 0.0 and hi >= 100.0  # a readable 0-100 m axis
    fig = evaluation_plot(frame, "laps").draw()
    assert fig.axes[0].get_ylim()[1] >= 1.0


def test_license_is_an_spdx_expression() -> None:
    meta = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    # a string (PEP 639): the license table made setuptools warn on every install
    assert meta["project"]["license"] == "GPL-2.0-or-later"
    assert any(r.startswith("setuptools>=77") for r in meta["build-system"]["requires"])
    deps = " ".join(meta["project"]["dependencies"])
    assert "imageio" in deps and "imageio-ffmpeg" in deps
