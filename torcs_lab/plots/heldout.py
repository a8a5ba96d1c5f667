"""Driving on unseen tracks against training steps: the periodic evaluations of a figure's
runs (``eval_every``), per variant, the mean over seeds with a min-max band.

Two measures per evaluation point, each over the run's held-out tracks (``eval_tracks``):
the metres driven before first leaving the road (mean over the tracks) and the number of
tracks lapped without leaving the road. The paper's Figure 3 claim ("the agent trained on
multiple tracks is able to traverse the bigger part of most [unseen] tracks") is about
this curve, so ``report`` draws it under the return curve.

A run evaluates at the end of the episode that crosses each multiple of its
``eval_every``, so seeds evaluate a few hundred steps apart; the mean over seeds is taken
per multiple (``mark``), the dots stay at the steps where each seed drove.
"""

from __future__ import annotations

import pandas as pd
from sqlalchemy import Engine

from torcs_lab.db import evaluations_frame, list_runs
from torcs_lab.plots.figures import legend_label, legend_layout

DISTANCE = "m before leaving the road (mean over held-out tracks)"
LAPPED = "held-out tracks lapped"


def heldout_curve_data(engine: Engine, runs: pd.DataFrame) -> pd.DataFrame:
    """Per run and evaluation step, the two measures. ``runs``: ``run_id``, ``variant``,
    ``label``, ``seed`` (one row per run, e.g. from a ``FigureData.raw``)."""
    cols = ["run_id", "variant", "label", "seed", "step", "mark", "metric", "value"]
    meta = runs[["run_id", "variant", "label", "seed"]].drop_duplicates("run_id")
    if meta.empty:
        return pd.DataFrame(columns=cols)
    ids = [int(i) for i in meta["run_id"]]
    infos = [r for r in list_runs(engine) if r.id in ids]
    held = {r.id: set(r.config.eval_tracks) for r in infos}
    every = {r.id: r.config.eval_every for r in infos}
    ev = evaluations_frame(engine, ids)
    ev = ev[ev["step"].notna()]
    ev = ev[[t in held.get(int(r), set()) for r, t in zip(ev["run_id"], ev["track"],
                                                         strict=True)]]
    if ev.empty:
        return pd.DataFrame(columns=cols)
    per = ev.groupby(["run_id", "step"]).agg(
        distance=("distance_before_offroad_m", "mean"),
        lapped=("laps", lambda s: int((s >= 1).sum()))).reset_index()
    long = per.melt(id_vars=["run_id", "step"], value_vars=["distance", "lapped"],
                    var_name="metric", value_name="value")
    long["metric"] = long["metric"].map({"distance": DISTANCE, "lapped": LAPPED})
    long["step"] = long["step"].astype(int)
    long["mark"] = [evaluation_mark(step, every.get(int(r)))
                    for r, step in zip(long["run_id"], long["step"], strict=True)]
    return long.merge(meta, on="run_id")[cols].sort_values(["metric", "run_id", "step"])


def evaluation_mark(step: int, eval_every: int | None) -> int:
    """The multiple of ``eval_every`` whose crossing triggered the evaluation at ``step``
    (the final evaluation, at the run's last step, is its own mark when off the grid)."""
    if not eval_every:
        return int(step)
    return int(step) // int(eval_every) * int(eval_every)


def heldout_summary(data: pd.DataFrame) -> pd.DataFrame:
    """Mean, min and max over seeds per variant, metric and evaluation mark (as ``step``)."""
    if data.empty:
        return pd.DataFrame(columns=["variant", "label", "metric", "step", "mean", "lo", "hi",
                                     "n_seeds"])
    return data.groupby(["variant", "label", "metric", "mark"], as_index=False).agg(
        mean=("value", "mean"), lo=("value", "min"), hi=("value", "max"),
        n_seeds=("value", "size")).rename(columns={"mark": "step"})


def draw_heldout(data: pd.DataFrame, label_order: list[str]):  # type: ignore[no-untyped-def]
    """The plotnine panel: one curve per variant, band over seeds, one facet per measure."""
    import plotnine as p9

    summ = heldout_summary(data)
    label_order = [legend_label(x) for x in label_order]
    for df in (summ, data):
        df["label"] = pd.Categorical(df["label"].astype(str).map(legend_label),
                                     categories=label_order)
        df["metric"] = pd.Categorical(df["metric"], categories=[DISTANCE, LAPPED])
    columns, extra = legend_layout(label_order)
    plot = (p9.ggplot(summ, p9.aes("step", "mean", color="label", fill="label"))
            + p9.geom_point(data, p9.aes("step", "value", color="label"), alpha=0.35,
                            size=1.2, inherit_aes=False)
            + p9.geom_line(size=0.8) + p9.geom_point(size=1.5)
            + p9.facet_wrap("~metric", ncol=2, scales="free_y")
            + p9.labs(x="training steps", y="", color="", fill="",
                      title="Held-out tracks, periodic evaluation (mean over seeds, "
                            "min-max band; dots: seeds)")
            + p9.theme_bw()
            + p9.theme(legend_position="bottom", figure_size=(8, 3.4 + extra),
                       plot_title=p9.element_text(size=9)))
    if summ["n_seeds"].max() > 1:
        plot += p9.geom_ribbon(p9.aes(ymin="lo", ymax="hi"), alpha=0.15, color="none")
    if columns is not None:
        plot += p9.guides(color=p9.guide_legend(ncol=columns), fill=p9.guide_legend(ncol=columns))
    return plot
