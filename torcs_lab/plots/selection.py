"""Which experiment draws which figure, and which of an experiment's runs a figure lacks.

Works on ``ExperimentOutline`` objects (``torcs_lab.common.records``): what the experiments
file says of an experiment (its ``figure = N``, variant labels, expected runs). The CLI
builds them with ``Experiment.outline()`` and hands them over; nothing here reads the file.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from torcs_lab.common.records import ExperimentOutline
from torcs_lab.plots.specs import FIGURES

Outlines = Mapping[str, ExperimentOutline]  # experiment name -> outline


@dataclass(frozen=True)
class FigureTarget:
    """One figure to draw: the experiment behind it, the paper's figure number (None: the
    experiment's own figure) and its outline (None: the experiments file lacks it)."""

    experiment: str
    figure: int | None
    outline: ExperimentOutline | None


def figure_experiment(figure: int, outlines: Outlines | None = None) -> str:
    """The experiment that draws the paper's ``figure``: the experiments file's
    ``figure = N`` wins (a renamed experiment still draws figure N), else ``FIGURES``."""
    for o in (outlines or {}).values():
        if o.figure == figure:
            return o.name
    if figure not in FIGURES:
        raise KeyError(f"figure {figure}: the paper's result figures are "
                       + ", ".join(map(str, FIGURES)))
    return FIGURES[figure].experiment


def select_figures(
    outlines: Outlines | None,
    *,
    figure: int | None = None,
    all_figures: bool = False,
    experiment: str | None = None,
) -> list[FigureTarget]:
    """The figures that ``report`` draws for exactly one of ``figure``, ``all_figures``
    (every figure in ``FIGURES``) or ``experiment`` (that experiment's figure: the
    paper's when its ``figure = N`` is one of them, else a figure of its own)."""
    if sum([figure is not None, all_figures, experiment is not None]) != 1:
        raise ValueError("give exactly one of a figure, all figures or an experiment")
    outlines = outlines or {}
    if experiment is not None:
        o = outlines.get(experiment)
        fig = o.figure if o is not None and o.figure in FIGURES else None
        return [FigureTarget(experiment, fig, o)]
    numbers = list(FIGURES) if all_figures else [figure]
    out = []
    for n in numbers:
        assert n is not None
        name = figure_experiment(n, outlines)
        out.append(FigureTarget(name, n, outlines.get(name)))
    return out


def choose_runs(
    runs: Iterable[tuple[int, str, int, str]], with_episodes: set[int]
) -> dict[tuple[str, int], tuple[int, str]]:
    """Per (variant, seed) the run a figure shows: the newest with episodes, but a done run
    beats an unfinished one. ``runs``: (run_id, variant, seed, status), oldest first.
    Returns (variant, seed) -> (run_id, status)."""
    chosen: dict[tuple[str, int], tuple[int, str]] = {}
    for rid, variant, seed, status in runs:
        if rid not in with_episodes and status != "done":
            continue
        prev = chosen.get((variant, seed))
        if prev is None or status == "done" or prev[1] != "done":
            chosen[(variant, seed)] = (rid, status)
    return chosen


def missing_runs(
    expected: Iterable[tuple[str, int]],
    chosen: Mapping[tuple[str, int], tuple[int, str]],
    runs: Iterable[tuple[int, str, int, str]],
) -> list[str]:
    """The expected (variant, seed) pairs without a done run, each saying why:
    ``"gradual seed 2 (status queued, no episodes)"``, ``"... (not in the database)"``,
    ``"... (unfinished: running)"``."""
    runs = list(runs)
    out = []
    for key in expected:
        variant, seed = key
        if key not in chosen:
            statuses = [st for _rid, v, s, st in runs if (v, s) == key]
            why = f"status {statuses[-1]}, no episodes" if statuses else "not in the database"
            out.append(f"{variant} seed {seed} ({why})")
        elif chosen[key][1] != "done":
            out.append(f"{variant} seed {seed} (unfinished: {chosen[key][1]})")
    return out
