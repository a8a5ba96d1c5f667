"""Figures and exports behind ``report``/``export`` (``show``/``compare`` summaries are in
``torcs_lab.plots.summary``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from sqlalchemy import Engine

from torcs_lab.common.records import ExperimentOutline
from torcs_lab.db import episodes_frame, get_run
from torcs_lab.paths import results_dir
from torcs_lab.plots.figures import FigureData, figure_data, label_order, write_figure
from torcs_lab.plots.specs import FIGURES, ExportFormat, XAxis


def export_run(
    engine: Engine, ref: str | int, fmt: ExportFormat, out: Path | None = None
) -> Path:
    """Write a run's episodes as CSV or Parquet (reward weights as ``w_<name>`` columns)."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"unknown export format {fmt!r}; allowed: csv, parquet")
    info = get_run(engine, ref)
    ep = episodes_frame(engine, [info.id])
    weights = pd.DataFrame(list(ep["reward_weights"]) if len(ep) else [], index=ep.index)
    ep = pd.concat([ep.drop(columns=["reward_weights"]), weights.add_prefix("w_")], axis=1)
    ep.insert(1, "experiment", info.experiment)
    ep.insert(2, "variant", info.variant)
    ep.insert(3, "seed", info.seed)
    out = out or results_dir() / "exports" / f"{info.name}.{fmt}"
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "csv":
        ep.to_csv(out, index=False)
    else:
        ep.to_parquet(out, index=False)
    return out


@dataclass
class Report:
    stem: str
    data: FigureData
    paths: list[Path]
    run_ids: list[int]


def figure_for(
    engine: Engine,
    experiment: str,
    *,
    outline: ExperimentOutline | None = None,
    figure: int | None = None,
    x: XAxis = "steps",
    window: int = 20,
    out_dir: Path | None = None,
    variants: Sequence[str] | None = None,
    name: str | None = None,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
) -> Report:
    """Draw and save the figure of ``experiment`` (the paper's Figure ``figure`` if set).

    ``outline`` (from the experiments file) gives the variant labels, the description and
    the runs to expect; without it no run can be reported missing. ``variants``: draw only
    these (in this order). ``name``: the files' stem (default ``figureN``, or the
    experiment's name). ``steps``: only runs of this step budget; ``seeds``: only these
    seeds.
    """
    spec = FIGURES.get(figure) if figure is not None else None
    description = outline.description if outline is not None else ""
    if spec is not None:
        title, stem, stacked = f"Figure {figure}. {spec.caption}", f"figure{figure}", spec.stacked
    else:
        title, stem, stacked = description or experiment, experiment, False
    fd = figure_data(
        engine,
        experiment,
        expected=list(outline.expected_runs) if outline is not None else None,
        labels=dict(outline.labels) if outline is not None else {},
        title=title,
        x=x,
        window=window,
        stacked=stacked,
        variants=variants,
        steps=steps,
        seeds=seeds,
    )
    stem = name or stem
    below = None
    if not fd.raw.empty:
        from torcs_lab.plots.heldout import draw_heldout, heldout_curve_data

        held = heldout_curve_data(engine, fd.raw)
        if not held.empty:
            below = draw_heldout(held, label_order(fd))
    paths = write_figure(fd, stem, out_dir, below=below)
    return Report(stem, fd, paths, sorted(fd.raw["run_id"].unique().tolist()))
