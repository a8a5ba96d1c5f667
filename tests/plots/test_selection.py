"""Which experiment draws which figure, and which runs a figure lacks
(torcs_lab.plots.selection, on ExperimentOutline objects)."""

from __future__ import annotations

from pathlib import Path

import pytest

from torcs_lab.common.records import ExperimentOutline
from torcs_lab.experiments.loader import load_experiments
from torcs_lab.plots.selection import (
    FigureTarget,
    choose_runs,
    figure_experiment,
    missing_runs,
    select_figures,
)
from torcs_lab.plots.specs import FIGURES

RENAMED = ExperimentOutline("my-sensors", "mine", figure=6, labels={"odd": "odd sensors"},
                            expected_runs=[("odd", 0), ("even", 0)])
QUICK = ExperimentOutline("quickstart", figure=None, expected_runs=[("default", 0)])
OUTLINES = {o.name: o for o in (RENAMED, QUICK)}


def test_the_files_figure_wins_over_the_built_in_table() -> None:
    assert figure_experiment(6) == FIGURES[6].experiment == "odd-vs-even"
    assert figure_experiment(6, OUTLINES) == "my-sensors"
    assert figure_experiment(3, OUTLINES) == "single-vs-multi-track"
    with pytest.raises(KeyError, match="figure 9: the paper's result figures are 3, 4, 5, 6, 7"):
        figure_experiment(9)


def test_select_figures() -> None:
    assert select_figures(OUTLINES, figure=6) == [FigureTarget("my-sensors", 6, RENAMED)]
    assert select_figures(None, figure=6) == [FigureTarget("odd-vs-even", 6, None)]
    every = select_figures(OUTLINES, all_figures=True)
    assert [(t.experiment, t.figure) for t in every] == [
        ("single-vs-multi-track", 3), ("growing-episode", 4), ("all-vs-half-sensors", 5),
        ("my-sensors", 6), ("reward-center-penalty", 7)]
    assert [t.outline for t in every] == [None, None, None, RENAMED, None]
    # an experiment draws the paper's figure when its `figure = N` is one, else its own
    assert select_figures(OUTLINES, experiment="my-sensors") == [
        FigureTarget("my-sensors", 6, RENAMED)]
    assert select_figures(OUTLINES, experiment="quickstart") == [
        FigureTarget("quickstart", None, QUICK)]
    assert select_figures(OUTLINES, experiment="nope") == [FigureTarget("nope", None, None)]
    odd = ExperimentOutline("x", figure=12)
    assert select_figures({"x": odd}, experiment="x") == [FigureTarget("x", None, odd)]
    for bad in ({}, {"figure": 3, "all_figures": True}, {"figure": 3, "experiment": "x"}):
        with pytest.raises(ValueError, match="exactly one"):
            select_figures(OUTLINES, **bad)  # type: ignore[arg-type]


def test_choose_runs_prefers_done_then_newest() -> None:
    runs = [(1, "a", 0, "done"), (2, "a", 0, "failed"), (3, "a", 1, "failed"),
            (4, "a", 1, "cancelled"), (5, "b", 0, "queued"), (6, "b", 1, "done")]
    with_episodes = {1, 2, 3, 4, 6}
    assert choose_runs(runs, with_episodes) == {
        ("a", 0): (1, "done"),  # the done run beats a newer failed one
        ("a", 1): (4, "cancelled"),  # none done: the newest with episodes
        ("b", 1): (6, "done"),  # b seed 0 has no episodes and is not done: not shown
    }


def test_missing_runs_say_why() -> None:
    runs = [(1, "a", 0, "done"), (4, "a", 1, "cancelled"), (5, "b", 0, "queued")]
    chosen = choose_runs(runs, {1, 4})
    expected = [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert missing_runs(expected, chosen, runs) == [
        "a seed 1 (unfinished: cancelled)",
        "b seed 0 (status queued, no episodes)",
        "b seed 1 (not in the database)",
    ]


def test_outline_of_an_experiment(tmp_path: Path) -> None:
    toml = tmp_path / "experiments.toml"
    toml.write_text('[defaults]\ntracks = ["g-track-1"]\nseeds = [0, 1]\n'
                    '[experiments.e]\ndescription = "d"\nfigure = 5\n'
                    '[experiments.e.variants.all]\nlabel = "all sensors"\n'
                    '[experiments.e.variants.half]\nseeds = [3]\n')
    exps = load_experiments(toml, check_tracks=False)
    assert exps.get("e").outline() == ExperimentOutline(
        "e", "d", 5, {"all": "all sensors", "half": "half"},
        [("all", 0), ("all", 1), ("half", 3)])
    assert exps.outlines() == {"e": exps.get("e").outline()}
