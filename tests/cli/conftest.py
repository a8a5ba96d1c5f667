from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import STANDIN

CLI_TOML = """
[defaults]
steps = 4000
seeds = [0, 1]
tracks = ["g-track-1"]
checkpoint_every = 2
episode = { kind = "constant", max_steps = 500 }

[experiments.single-vs-multi-track]
description = "Training on one track vs. on five tracks."
figure = 3

[experiments.single-vs-multi-track.variants.one-track]
label = "1 track"

[experiments.single-vs-multi-track.variants.five-tracks]
label = "5 tracks"
tracks = ["g-track-1", "forza", "aalborg", "alpine-1", "wheel-1"]

[experiments.reward-center-penalty]
figure = 7
seeds = [0]

[experiments.reward-center-penalty.variants.removed]
reward.center = 0.0
[experiments.reward-center-penalty.variants.halved]
reward.center = 0.5
[experiments.reward-center-penalty.variants.gradual]
reward.center = { kind = "linear", start = 1.0, end = 0.0, episodes = 4 }

[experiments.quickstart]
seeds = [0]
steps = 2000
"""


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A results folder of its own, the stand-in trainer, a small experiments file."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TORCS_LAB_DB", f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}")
    monkeypatch.setenv("TORCS_LAB_RESULTS", str(tmp_path / "results"))
    monkeypatch.setenv("TORCS_LAB_TRAINER", STANDIN)
    (tmp_path / "experiments.toml").write_text(CLI_TOML)
    from torcs_lab.cli import options

    for c in (options.console, options.err):  # tables unwrapped
        monkeypatch.setattr(c, "width", 250)
    return tmp_path

