"""A config done in one experiment is not trained again for another: the run is recorded as
a copy (episodes and evaluations) with a note naming the run that trained it."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from cli_helpers import invoke

from torcs_lab import db
from torcs_lab.common.records import EvaluationRecord

TOML = """
[defaults]
steps = 1500
seeds = [0]
tracks = ["g-track-1"]
episode = { kind = "constant", max_steps = 500 }

[experiments.first.variants.shared]
[experiments.first.variants.other]
tracks = ["forza"]

[experiments.second.variants.same]
[experiments.second.variants.different]
episode = { kind = "growing", start = 300, increment = 100 }
"""


def _episodes(run: int) -> pd.DataFrame:
    return db.episodes_frame(db.open_engine(), [run]).drop(columns=["run_id", "created"])


def test_identical_config_is_copied_not_trained(workdir: Path) -> None:
    (workdir / "experiments.toml").write_text(TOML)
    invoke("run", "first")
    engine = db.open_engine()
    db.record_evaluation(engine, 1, EvaluationRecord("latest.pt", "g-track-2", 0, 12.0, [],
                                                     1, 0.0, step=1500))
    res = invoke("run", "second")
    lines = res.stdout.splitlines()
    assert lines[0] == ("run3: same config as run1 (first/shared, seed 0): trained once; its "
                        "episodes and evaluations are copied")
    assert "queued 1 run(s) of second: run4" in lines  # only the different variant trains
    copy, source = db.get_run(engine, 3), db.get_run(engine, 1)
    assert (copy.experiment, copy.variant, copy.status) == ("second", "same", "done")
    assert copy.config_hash == source.config_hash and copy.checkpoint_dir is None
    pd.testing.assert_frame_equal(_episodes(3), _episodes(1))
    assert copy.n_episodes == source.n_episodes == len(_episodes(1)) > 0
    assert (copy.smoothed_return, copy.steps_done) == (source.smoothed_return,
                                                       source.steps_done)
    assert [(e.track, e.step) for e in db.evaluations_of(engine, 3)] == [("g-track-2", 1500)]
    # once copied it is the experiment's own done run
    assert "skipped 2 run(s) already done" in invoke("run", "second").stdout
    # --no-reuse trains it anew in a fresh experiment of the same config
    (workdir / "experiments.toml").write_text(TOML + "\n[experiments.third.variants.v]\n")
    res = invoke("run", "third", "--no-reuse")
    assert "same config" not in res.stdout and "queued 1 run(s) of third: run5" in res.stdout
