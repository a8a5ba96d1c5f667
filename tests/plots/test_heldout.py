"""The held-out panel's data on a real (committed) database: seeds evaluate a few hundred
steps apart, and the mean over seeds is taken per evaluation mark, not per exact step."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from torcs_lab import db
from torcs_lab.plots.heldout import (
    LAPPED,
    evaluation_mark,
    heldout_curve_data,
    heldout_summary,
)

PAPER = Path(__file__).parents[2] / "results" / "paper" / "torcs-lab.db"


def test_evaluation_mark_is_the_multiple_crossed() -> None:
    assert evaluation_mark(31_691, 30_000) == 30_000
    assert evaluation_mark(150_000, 30_000) == 150_000
    assert evaluation_mark(1_234, None) == 1_234


def test_seeds_are_averaged_per_mark(tmp_path: Path) -> None:
    path = tmp_path / "paper.db"
    shutil.copy(PAPER, path)
    engine = db.open_engine(f"sqlite:///{path}")
    runs = [r for r in db.list_runs(engine)
            if r.experiment == "single-vs-multi-track" and r.variant == "five-tracks"]
    assert len(runs) == 3
    meta = pd.DataFrame([{"run_id": r.id, "variant": r.variant, "label": r.variant,
                          "seed": r.seed} for r in runs])
    data = heldout_curve_data(engine, meta)
    assert data["step"].nunique() > data["mark"].nunique()  # the seeds' steps differ
    summ = heldout_summary(data)
    every = runs[0].config.eval_every
    assert set(summ["step"]) == {every * k for k in range(1, 6)}
    assert (summ["n_seeds"] == 3).all()
    lapped = summ[summ.metric == LAPPED].set_index("step")
    # the last point: run6 lapped all 4 held-out tracks, runs 4 and 5 none
    assert lapped.loc[150_000, "mean"] == 4 / 3 and lapped.loc[150_000, "hi"] == 4
