"""The paper's result figures and the plot vocabulary, without pandas or plotnine.

Light enough for the CLI to build its ``--figure``, ``--x`` and ``--format`` choices from
at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

XAxis = Literal["steps", "episodes"]
ExportFormat = Literal["csv", "parquet"]


@dataclass(frozen=True)
class FigureSpec:
    number: int
    experiment: str  # the experiment that draws it unless experiments.toml says otherwise
    caption: str  # the paper's caption
    stacked: bool = False  # one panel per variant, stacked (Figure 7)


FIGURES: dict[int, FigureSpec] = {
    3: FigureSpec(3, "single-vs-multi-track", "Training on one track vs. on five tracks."),
    4: FigureSpec(4, "growing-episode", "Training with a constant vs. a growing episode length."),
    5: FigureSpec(5, "all-vs-half-sensors", "Training with all vs. half of the sensors."),
    6: FigureSpec(6, "odd-vs-even", "Training with even-indexed vs. odd-indexed sensors."),
    7: FigureSpec(
        7,
        "reward-center-penalty",
        "Reward function experiments. From top to bottom: Removed track center distance "
        "penalty, halved track center distance penalty, gradually reduced track center "
        "distance penalty.",
        stacked=True,
    ),
}
