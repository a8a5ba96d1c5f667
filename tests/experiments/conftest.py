"""Queue and runner tests run on SQLite and on PostgreSQL: ``db_url`` is the root
conftest's parametrized fixture (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

STANDIN = f"{Path(__file__).with_name('standin_trainer.py')}:StandInTrainer"

MINI_TOML = """
[defaults]
steps = 6000
seeds = [0, 1]
tracks = ["g-track-1"]
checkpoint_every = 2
episode = { kind = "constant", max_steps = 1000 }

[experiments.mini]
description = "two variants for tests"

[experiments.mini.variants.a]
label = "variant A"

[experiments.mini.variants.b]
label = "variant B"
reward.center = 0.5
"""


@pytest.fixture
def mini_toml(tmp_path: Path) -> Path:
    p = tmp_path / "experiments.toml"
    p.write_text(MINI_TOML)
    return p


@pytest.fixture
def standin(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("TORCS_LAB_TRAINER", STANDIN)
    return STANDIN
