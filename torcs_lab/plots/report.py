"""Summaries behind ``show``/``compare``/``report``/``export`` (the CLI only prints them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from sqlalchemy import Engine

from torcs_lab.common.records import ExperimentOutline
from torcs_lab.db import RunInfo, best_baseline_lap, episodes_frame, get_run
from torcs_lab.paths import results_dir
from torcs_lab.plots.figures import FigureData, figure_data, write_figure
from torcs_lab.plots.specs import FIGURES, ExportFormat, XAxis

SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float] | np.ndarray, width: int = 60) -> str:
    """Unicode sparkline of ``values`` (averaged into at most ``width`` buckets)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return ""
    if v.size > width:
        v = np.array([b.mean() for b in np.array_split(v, width)])
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < 1e-12:
        return SPARK[3] * v.size
    idx = ((v - lo) / (hi - lo) * (len(SPARK) - 1)).round().astype(int)
    return "".join(SPARK[i] for i in idx)


@dataclass
class RunSummary:
    """What ``show`` and ``compare`` print for one run."""

    info: RunInfo
    episodes: int
    steps: int
    final_return: float | None
    best_return: float | None
    mean_last: float | None
    last_n: int
    steps_to_threshold: int | None
    threshold: float | None
    wall_s: float
    best_laps: dict[str, float] = field(default_factory=dict)  # track -> best lap s
    baseline_ratio: dict[str, tuple[str, float]] = field(default_factory=dict)
    returns: list[float] = field(default_factory=list)


def summarize_run(
    engine: Engine,
    ref: str | int,
    *,
    last_n: int = 20,
    threshold: float | None = None,
    window: int = 20,
) -> RunSummary:
    info = get_run(engine, ref)
    ep = episodes_frame(engine, [info.id])
    if ep.empty:
        return RunSummary(info, 0, info.steps_done, None, None, None, last_n, None, threshold, 0.0)
    ret = ep["episode_return"].astype(float)
    steps_end = ep["global_step"] + ep["length"]
    reach = None
    if threshold is not None:
        smooth = ret.rolling(window, min_periods=1).mean()
        hit = np.flatnonzero(smooth.to_numpy() >= threshold)
        reach = int(steps_end.iloc[hit[0]]) if hit.size else None
    best_laps: dict[str, float] = {}
    ratios: dict[str, tuple[str, float]] = {}
    laps = ep.dropna(subset=["best_lap_s"])
    for track, g in laps.groupby("track"):
        best_laps[str(track)] = float(g["best_lap_s"].min())
        base = best_baseline_lap(engine, str(track), info.config.car)
        if base is not None and base[1] > 0:
            ratios[str(track)] = (base[0], best_laps[str(track)] / base[1])
    return RunSummary(
        info=info,
        episodes=len(ep),
        steps=int(max(steps_end.max(), info.steps_done)),
        final_return=float(ret.iloc[-1]),
        best_return=float(ret.max()),
        mean_last=float(ret.tail(last_n).mean()),
        last_n=last_n,
        steps_to_threshold=reach,
        threshold=threshold,
        wall_s=float(ep["wall_s"].sum()),
        best_laps=best_laps,
        baseline_ratio=ratios,
        returns=ret.tolist(),
    )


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
) -> Report:
    """Draw and save the figure of ``experiment`` (the paper's Figure ``figure`` if set).

    ``outline`` (from the experiments file) gives the variant labels, the description and
    the runs to expect; without it no run can be reported missing.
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
    )
    paths = write_figure(fd, stem, out_dir)
    return Report(stem, fd, paths, sorted(fd.raw["run_id"].unique().tolist()))
