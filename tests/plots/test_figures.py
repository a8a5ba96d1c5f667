"""Figures: the data behind them (asserted), the files written, missing runs reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from torcs_lab import db
from torcs_lab.experiments.loader import load_experiments
from torcs_lab.experiments.queue import queue_runs
from torcs_lab.experiments.runner import run_worker
from torcs_lab.plots.figures import figure_data, legend_label, legend_layout, write_figure
from torcs_lab.plots.report import figure_for
from torcs_lab.plots.summary import sparkline

STANDIN = f"{Path(__file__).parents[1] / 'experiments' / 'standin_trainer.py'}:StandInTrainer"

TOML = """
[defaults]
steps = 5000
seeds = [0, 1, 2]
tracks = ["g-track-1"]
episode = { kind = "constant", max_steps = 500 }

[experiments.reward-center-penalty]
figure = 7
[experiments.reward-center-penalty.variants.removed]
label = "Removed track center distance penalty"
reward.center = 0.0
[experiments.reward-center-penalty.variants.halved]
label = "Halved track center distance penalty"
reward.center = 0.5
[experiments.reward-center-penalty.variants.gradual]
label = "Gradually reduced track center distance penalty"
reward.center = { kind = "linear", start = 1.0, end = 0.0, episodes = 5 }
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Figure 7's runs by the stand-in trainer, except `gradual` seed 2 (left queued)."""
    tmp = tmp_path_factory.mktemp("fig")
    (tmp / "e.toml").write_text(TOML)
    url = f"sqlite:///{tmp / 'r.db'}"
    exp = load_experiments(tmp / "e.toml").get("reward-center-penalty")
    engine = db.open_engine(url)
    ids = queue_runs(engine, exp.runs()).todo
    run_worker(url, run_ids=ids[:-1], trainer_spec=STANDIN)
    return engine, exp, tmp


def _fd(trained, **kw):  # type: ignore[no-untyped-def]
    engine, exp, _ = trained
    return figure_data(
        engine,
        exp.name,
        expected=[(r.variant, r.seed) for r in exp.runs()],
        labels={v.name: v.label for v in exp.variants.values()},
        stacked=True,
        **kw,
    )


def test_raw_data_is_every_episode_with_its_rolling_mean(trained) -> None:  # type: ignore[no-untyped-def]
    engine = trained[0]
    with pytest.warns(UserWarning, match="gradual seed 2"):
        fd = _fd(trained, window=3)
    raw = fd.raw
    assert len(raw) == 8 * 10  # 8 finished runs x 10 episodes of 500 steps
    assert set(raw["variant"]) == {"removed", "halved", "gradual"}
    r1 = raw[raw.run_id == 1]
    ep = db.episodes_frame(engine, [1])
    assert r1["ret"].tolist() == ep["episode_return"].tolist()
    assert r1["x"].tolist() == list(range(500, 5001, 500))  # steps at each episode's end
    expect = ep["episode_return"].rolling(3, min_periods=1).mean().to_numpy()
    np.testing.assert_allclose(r1["smooth"].to_numpy(), expect)


def test_summary_is_mean_and_band_across_seeds(trained) -> None:  # type: ignore[no-untyped-def]
    with pytest.warns(UserWarning):
        fd = _fd(trained, window=1, x="episodes")
    halved = fd.summary[fd.summary.variant == "halved"]
    assert set(halved["n_seeds"]) == {3}
    raw = fd.raw[fd.raw.variant == "halved"]
    last = raw[raw.episode == 9]["ret"]
    final = halved.iloc[-1]
    assert final["x"] == 9
    assert final["mean"] == pytest.approx(last.mean())
    assert (final["lo"], final["hi"]) == (pytest.approx(last.min()), pytest.approx(last.max()))
    gradual = fd.summary[fd.summary.variant == "gradual"]
    assert set(gradual["n_seeds"]) == {2}


def test_missing_runs_are_listed_and_noted_in_the_caption(trained) -> None:  # type: ignore[no-untyped-def]
    with pytest.warns(UserWarning):
        fd = _fd(trained)
    assert fd.missing == ["gradual seed 2 (status queued, no episodes)"]
    assert "MISSING: gradual seed 2" in fd.caption


def test_figure7_files_are_written_with_three_stacked_panels(trained) -> None:  # type: ignore[no-untyped-def]
    engine, exp, tmp = trained
    with pytest.warns(UserWarning):
        rep = figure_for(engine, exp.name, outline=exp.outline(), figure=7, out_dir=tmp / "figs")
    assert [p.name for p in rep.paths] == ["figure7.png", "figure7.pdf"]
    assert all(p.stat().st_size > 5000 for p in rep.paths)
    assert rep.data.title.startswith("Figure 7. Reward function experiments")
    assert rep.data.stacked and rep.data.variant_order == ["removed", "halved", "gradual"]
    assert rep.run_ids == list(range(1, 9))


def test_empty_experiment_is_an_error_naming_what_is_missing(trained) -> None:  # type: ignore[no-untyped-def]
    engine, _, tmp = trained
    with pytest.warns(UserWarning):
        fd = figure_data(engine, "growing-episode", expected=[("constant", 0)])
    assert fd.raw.empty and fd.missing == ["constant seed 0 (not in the database)"]
    with pytest.raises(ValueError, match="no episodes.*constant seed 0"):
        write_figure(fd, "figure4", tmp)


def test_sparkline() -> None:
    assert sparkline([0, 1, 2, 3, 4, 5, 6, 7]) == "▁▂▃▄▅▆▇█"
    assert len(sparkline(list(range(1000)), width=40)) == 40
    assert sparkline([]) == ""


def test_a_long_legend_goes_in_columns_and_the_figure_grows() -> None:
    """Fourteen ~60-character variant labels in one bottom row ran off both edges of the
    beyond figure, and so did three of 45-64 characters (beyond-speed-limit): a legend
    longer than one row has two columns (one where a label is too long for half the
    width) and rows of height."""
    assert legend_layout(["5 tracks"]) == (None, 0.0)
    assert legend_layout(["odd", "even", "all", "half"]) == (None, 0.0)
    columns, extra = legend_layout([f"final recipe + ingredient number {i:02d}" for i in range(14)])
    assert columns == 2
    assert extra == pytest.approx(7 * 0.22)
    assert legend_layout([f"final recipe + ingredient number {i:02d}"
                          for i in range(15)])[1] > extra
    three = ["final recipe + random start",
             "final recipe + random start + a speed limit rising over the run",
             "final recipe + random start + discount 0.995"]
    assert legend_layout(three) == (1, pytest.approx(3 * 0.22))
    # a label past one line's width is wrapped (it ran off both edges), each line a row
    long = "final recipe + random start + discount 0.985 + exploration kept at 30 % + " \
           "crash memory following the crashes + brake exploration kept + a free centre band"
    wrapped = legend_label(long)
    assert "\n" in wrapped and max(len(x) for x in wrapped.split("\n")) <= 110
    assert wrapped.replace("\n", " ") == long and legend_label("5 tracks") == "5 tracks"
    assert legend_layout([long, "final recipe"]) == (1, pytest.approx(3 * 0.22))


def test_steps_keeps_one_budget_of_a_variant_run_at_several(tmp_path: Path) -> None:
    """beyond's unscaled-5step ran seeds 0-4 at 150,000 steps, then seeds 0-2 at 300,000."""
    import shutil

    shutil.copy(Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db",
                tmp_path / "beyond.db")
    engine = db.open_engine(f"sqlite:///{tmp_path / 'beyond.db'}")
    budgets = {r.id: r.steps for r in db.list_runs(engine) if r.variant == "unscaled-5step"}
    assert {150_000, 300_000} <= set(budgets.values())
    for steps in (150_000, 300_000):
        fd = figure_data(engine, "beyond", variants=["unscaled-5step"], steps=steps)
        drawn = set(fd.raw["run_id"].unique())
        assert drawn and all(budgets[i] == steps for i in drawn)
    mixed = set(figure_data(engine, "beyond", variants=["unscaled-5step"]).raw["run_id"])
    assert {budgets[i] for i in mixed} == {150_000, 300_000}  # the newest of each seed


def test_seeds_draws_rows_over_the_same_seeds(tmp_path: Path) -> None:
    """beyond's brake recipe (the long-named row) ran eight seeds; its lap-time rows three."""
    import shutil

    shutil.copy(Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db",
                tmp_path / "beyond.db")
    engine = db.open_engine(f"sqlite:///{tmp_path / 'beyond.db'}")
    recipe = ("unscaled-5step-invert-random-start-gamma-985-noise-floor-crash-replay-follow-"
              "brake-noise")
    rows = [recipe, "brake-recipe-steer-cost"]
    every = figure_data(engine, "beyond", variants=rows, steps=300_000)
    assert set(every.raw.loc[every.raw["variant"] == recipe, "seed"]) == set(range(8))
    fd = figure_data(engine, "beyond", variants=rows, steps=300_000, seeds=[0, 1, 2],
                     expected=[(recipe, s) for s in range(8)])
    assert {v: set(g["seed"]) for v, g in fd.raw.groupby("variant")} == {
        recipe: {0, 1, 2}, "brake-recipe-steer-cost": {0, 1, 2}}
    assert fd.missing == []  # the expected seeds 3-7 are left out, not missing
