"""The figure of a Ray Tune study (``torcs-lab tune``): every trial's smoothed return
against training steps (the best three in colour), and the study's metric against each
searched value (one panel per key; the best trial marked).

``rows`` are the study's trials best first, as ``experiments.tune.study_rows`` gives
them: ``run``, ``status``, ``params`` (key -> value), ``metric``.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import Engine

from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db import episodes_frame
from torcs_lab.plots.figures import figures_dir

TOP = 3


def study_frames(engine: Engine, rows: list[dict[str, Any]]) -> tuple[pd.DataFrame,
                                                                        pd.DataFrame]:
    """(curves, points): the smoothed return per episode of every trial's run, and one
    row per trial x searched key with the key's value and the trial's metric."""
    names = {r["run"]: f"run{r['run']}" for r in rows}
    rank = {r["run"]: i for i, r in enumerate(rows)}
    ep = episodes_frame(engine, list(names), columns=["run_id", "index", "global_step",
                                                      "length", "episode_return"])
    if not ep.empty:
        ep["step"] = ep["global_step"] + ep["length"]
        ep["smooth"] = ep.groupby("run_id")["episode_return"].transform(
            lambda s: s.rolling(SMOOTHING_EPISODES, min_periods=1).mean())
        ep["trial"] = ep["run_id"].map(
            lambda r: names[r] if rank[r] < TOP else "other trials")
    points = pd.DataFrame([
        {"key": k, "value": float(v), "metric": r["metric"],
         "best": "best" if i == 0 else ("stopped early" if r.get("early") else r["status"])}
        for i, r in enumerate(rows) for k, v in r["params"].items()
        if isinstance(v, int | float) and not isinstance(v, bool) and r["metric"] is not None])
    return ep, points


def write_study_figure(engine: Engine, stem: str, rows: list[dict[str, Any]], metric: str,
                       out_dir: Path | None = None) -> list[Path]:
    """``<stem>.png`` and ``.pdf`` under ``results/figures`` (``out_dir``)."""
    import plotnine as p9

    curves, points = study_frames(engine, rows)
    if curves.empty:
        raise ValueError(f"{stem}: no episodes of its trials in the database to draw")
    top = [f"run{r['run']}" for r in rows[:TOP]]
    order = [*top, "other trials"]
    curves["trial"] = pd.Categorical(curves["trial"], categories=order)
    palette = ["#d62728", "#1f77b4", "#2ca02c"]
    colours = {name: palette[i] for i, name in enumerate(top)} | {"other trials": "#bbbbbb"}
    plot = (p9.ggplot(curves, p9.aes("step", "smooth", group="run_id", colour="trial"))
            + p9.geom_line(size=0.6)
            + p9.scale_colour_manual(values=colours, drop=False)
            + p9.labs(x="training steps", y=f"return (rolling mean of {SMOOTHING_EPISODES})",
                      colour="", title=f"{stem}: {len(rows)} trial(s), best first: "
                      + ", ".join(top))
            + p9.theme_bw() + p9.theme(figure_size=(8, 4.5)))
    if not points.empty:
        below = (p9.ggplot(points, p9.aes("value", "metric", colour="best"))
                 + p9.geom_point(size=2)
                 + p9.facet_wrap("~key", scales="free_x")
                 + p9.labs(x="value", y=metric, colour="")
                 + p9.theme_bw() + p9.theme(figure_size=(8, 3.6)))
        from plotnine.composition import Stack

        plot = Stack([plot, below]) & p9.theme(figure_size=(8, 8.1))  # type: ignore[list-item]
    out_dir = out_dir or figures_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.pdf"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for p in paths:
            plot.save(p, dpi=150, verbose=False)
    return paths
