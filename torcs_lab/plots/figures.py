"""The paper's Figures 3-7 (and the same figure for any experiment) from the database.

Every figure is drawn from a ``FigureData`` (``figure_data``): the episodes behind it
(``raw``), the per-variant curve across seeds (``summary``) and the runs it lacks
(``missing``). Tests assert on these frames; ``draw`` turns them into a plotnine plot
and ``write_figure`` saves PNG and PDF under ``results/figures/``.

x is training steps (the run's step counter at the end of each episode) or episodes;
y is the episode return: raw as a faint line, a rolling mean on top. With several
seeds the curve is the mean over seeds with a min-max band.
"""

from __future__ import annotations

import textwrap
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from torcs_lab.db import episodes_frame
from torcs_lab.db.models import Experiment as ExperimentRow
from torcs_lab.db.models import Run
from torcs_lab.paths import results_dir
from torcs_lab.plots.selection import choose_runs, missing_runs
from torcs_lab.plots.specs import FIGURES, FigureSpec, XAxis

__all__ = ["FIGURES", "FigureData", "FigureSpec", "XAxis", "compare_data", "draw", "figure_data",
           "figures_dir", "write_figure"]

GRID_POINTS = 200
DRAWN_POINTS = 2000  # per run: see thin_for_drawing


@dataclass
class FigureData:
    """What a figure is drawn from."""

    title: str
    x: XAxis
    raw: pd.DataFrame  # run_id, run, variant, label, seed, episode, step, x, ret, smooth
    summary: pd.DataFrame  # variant, label, x, mean, lo, hi, n_seeds
    missing: list[str] = field(default_factory=list)
    stacked: bool = False
    variant_order: list[str] = field(default_factory=list)

    @property
    def caption(self) -> str:
        notes = []
        if not self.raw.empty and self.raw["seed"].nunique() > 1:
            notes.append("line: mean over seeds of the rolling mean; band: min-max over seeds")
        if self.missing:
            notes.append("MISSING: " + "; ".join(self.missing))
        # Wrapped: plotnine does not wrap captions, and a long list of missing runs
        # would run off the figure's edge.
        return "\n".join(textwrap.fill(n, width=120) for n in notes)


def _smooth(df: pd.DataFrame, window: int) -> pd.DataFrame:
    df = df.sort_values(["run_id", "episode"]).copy()
    df["smooth"] = df.groupby("run_id")["ret"].transform(
        lambda s: s.rolling(window, min_periods=1).mean()
    )
    return df


def _summary(raw: pd.DataFrame) -> pd.DataFrame:
    """Mean / min / max over seeds on a common x grid (each run interpolated within its
    own x range, so a shorter run does not drag the mean down past its end)."""
    out = []
    for (variant, label), g in raw.groupby(["variant", "label"], sort=False):
        xmax = g["x"].max()
        grid = np.linspace(g["x"].min(), xmax, GRID_POINTS) if len(g) > 1 else g["x"].to_numpy()
        curves = []
        for _, r in g.groupby("run_id"):
            xs, ys = r["x"].to_numpy(float), r["smooth"].to_numpy(float)
            y = np.interp(grid, xs, ys)
            y[(grid < xs.min()) | (grid > xs.max())] = np.nan
            curves.append(y)
        m = np.vstack(curves)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out.append(
                pd.DataFrame(
                    {
                        "variant": variant,
                        "label": label,
                        "x": grid,
                        "mean": np.nanmean(m, axis=0),
                        "lo": np.nanmin(m, axis=0),
                        "hi": np.nanmax(m, axis=0),
                        "n_seeds": np.sum(~np.isnan(m), axis=0),
                    }
                )
            )
    cols = ["variant", "label", "x", "mean", "lo", "hi", "n_seeds"]
    return pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=cols)


def _frame(
    engine: Engine, runs: list[tuple[int, str, str, int]], x: XAxis, window: int
) -> pd.DataFrame:
    """runs: (run_id, variant, label, seed)."""
    ep = episodes_frame(engine, [r[0] for r in runs],
                        columns=("run_id", "index", "global_step", "length", "episode_return"))
    meta = pd.DataFrame(runs, columns=["run_id", "variant", "label", "seed"])
    cols = ["run_id", "run", "variant", "label", "seed", "episode", "step", "x", "ret", "smooth"]
    if ep.empty:
        return pd.DataFrame(columns=cols)
    df = ep.merge(meta, on="run_id")
    df = df.rename(columns={"index": "episode", "episode_return": "ret"})
    df["step"] = df["global_step"] + df["length"]
    df["x"] = df["step"] if x == "steps" else df["episode"]
    df["run"] = "run" + df["run_id"].astype(str)
    return _smooth(df, window)[cols].reset_index(drop=True)


def figure_data(
    engine: Engine,
    experiment: str,
    *,
    expected: list[tuple[str, int]] | None = None,
    labels: dict[str, str] | None = None,
    title: str | None = None,
    x: XAxis = "steps",
    window: int = 20,
    stacked: bool = False,
    variants: Sequence[str] | None = None,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
) -> FigureData:
    """The data of ``experiment``'s figure: per (variant, seed) the newest run with
    episodes (preferring done ones; ``selection.choose_runs``). ``expected`` (variant, seed)
    pairs, from experiments.toml, are checked: those without a done run are listed in
    ``missing`` (``selection.missing_runs``). ``variants``: only these, in this order (a
    name neither ``expected`` nor the database knows raises ``ValueError``). ``steps``:
    only runs of this step budget, so that a row is not a mix of budgets. ``seeds``: only
    runs (and expected runs) of these seeds, so that rows with more seeds than others are
    drawn over the same ones."""
    labels = labels or {}
    with Session(engine) as s:
        rows = s.execute(
            select(Run.id, Run.variant, Run.seed, Run.status, Run.n_episodes, Run.steps)
            .join(ExperimentRow)
            .where(ExperimentRow.name == experiment)
            .order_by(Run.id)
        ).all()
    if steps is not None:
        rows = [r for r in rows if r.steps == steps]
    if seeds is not None:
        rows = [r for r in rows if r.seed in seeds]
        expected = [e for e in expected or [] if e[1] in seeds]
    if variants is not None:
        known = list(dict.fromkeys([v for v, _ in expected or []] + [r.variant for r in rows]))
        unknown = [v for v in variants if v not in known]
        if unknown:
            raise ValueError(f"experiment {experiment!r} has no variant "
                             f"{', '.join(map(repr, unknown))}; it has: {', '.join(known)}")
        rows = [r for r in rows if r.variant in variants]
        expected = sorted((e for e in expected or [] if e[0] in variants),
                          key=lambda e: (list(variants).index(e[0]), e[1]))
    have_eps = {r.id for r in rows if r.n_episodes}
    runs = [(r.id, r.variant, r.seed, r.status) for r in rows]
    chosen = choose_runs(runs, have_eps)
    missing = missing_runs(expected or [], chosen, runs)
    order = list(variants) if variants is not None else \
        list(dict.fromkeys([v for v, _ in expected or []] + [k[0] for k in chosen]))
    shown = [(rid, v, labels.get(v, v), seed) for (v, seed), (rid, _) in chosen.items()]
    raw = _frame(engine, shown, x, window)
    fd = FigureData(title or experiment, x, raw, _summary(raw), missing, stacked, order)
    for m in missing:
        warnings.warn(f"{experiment}: missing run {m}", stacklevel=2)
    return fd


def compare_data(
    engine: Engine, run_ids: list[int], *, x: XAxis = "steps", window: int = 20
) -> FigureData:
    """Overlay data for ``torcs-lab compare``: one curve per run."""
    with Session(engine) as s:
        rows = s.execute(
            select(Run.id, Run.variant, Run.seed, ExperimentRow.name)
            .join(ExperimentRow)
            .where(Run.id.in_(run_ids))
        ).all()
    runs = [
        (r.id, f"run{r.id}", f"run{r.id} ({r.name}/{r.variant}, seed {r.seed})", 0) for r in rows
    ]
    raw = _frame(engine, runs, x, window)
    raw["seed"] = 0
    return FigureData(
        "Comparison of " + ", ".join(f"run{i}" for i in run_ids),
        x,
        raw,
        _summary(raw),
        [],
        False,
        [f"run{i}" for i in run_ids],
    )


def thin_for_drawing(raw: pd.DataFrame, points: int = DRAWN_POINTS) -> pd.DataFrame:
    """At most ``points`` rows per run, for drawing only: a run with more episodes has its
    returns averaged over consecutive episodes (and its x at the group's last episode), so a
    million-episode figure draws as fast as a small one. The frames tests read are whole."""
    if raw.empty or raw.groupby("run_id").size().max() <= points:
        return raw
    parts = []
    for _, g in raw.groupby("run_id", sort=False):
        if len(g) <= points:
            parts.append(g)
            continue
        group = np.arange(len(g)) * points // len(g)
        agg = g.groupby(group).agg({**{c: "last" for c in g.columns if c not in
                                       ("ret", "smooth")}, "ret": "mean", "smooth": "last"})
        parts.append(agg[g.columns])
    return pd.concat(parts, ignore_index=True)


def draw(fd: FigureData):  # type: ignore[no-untyped-def]
    """The plotnine plot of ``fd``."""
    import plotnine as p9

    raw = thin_for_drawing(fd.raw.copy())
    summ = fd.summary.copy()
    label_order = list(
        dict.fromkeys(
            [
                raw.loc[raw.variant == v, "label"].iloc[0]
                for v in fd.variant_order
                if (raw.variant == v).any()
            ]
            + list(raw["label"].unique())
        )
    )
    label_order = [legend_label(x) for x in label_order]
    for df in (raw, summ):
        df["label"] = pd.Categorical(df["label"].astype(str).map(legend_label),
                                     categories=label_order)
    xlab = "training steps" if fd.x == "steps" else "episodes"
    columns, extra = legend_layout(label_order)
    plot = (
        p9.ggplot()
        + p9.geom_line(raw, p9.aes("x", "ret", color="label", group="run"), alpha=0.18, size=0.3)
        + p9.labs(
            x=xlab,
            y="episode return",
            color="",
            fill="",
            title=textwrap.fill(fd.title, width=68),
            caption=fd.caption or None,
        )
        + p9.theme_bw()
        + p9.theme(
            legend_position="bottom",
            figure_size=(8, (7 if fd.stacked else 4.5) + extra),
            plot_caption=p9.element_text(size=7, ha="left"),
        )
    )
    if columns is not None:
        plot += p9.guides(color=p9.guide_legend(ncol=columns),
                          fill=p9.guide_legend(ncol=columns))
    if raw["seed"].nunique() > 1 and not summ.empty:
        plot += p9.geom_ribbon(summ, p9.aes("x", ymin="lo", ymax="hi", fill="label"), alpha=0.2)
        plot += p9.geom_line(summ, p9.aes("x", "mean", color="label"), size=0.8)
    else:
        plot += p9.geom_line(raw, p9.aes("x", "smooth", color="label", group="run"), size=0.8)
    if fd.stacked:
        plot += p9.facet_wrap("~label", ncol=1, scales="free_y")
        plot += p9.theme(legend_position="none")
    return plot


LEGEND_LINE = 110
"""Characters of one legend entry's line across the 8-inch figure, key and margin aside."""


def legend_label(label: str) -> str:
    """``label`` as the legend shows it: wrapped past ``LEGEND_LINE`` characters (a
    ~170-character variant label in one line ran off both edges of the figure)."""
    return textwrap.fill(str(label), width=LEGEND_LINE)


def legend_layout(labels: Sequence[str]) -> tuple[int | None, float]:
    """(columns, extra inches of figure height) of a bottom legend of ``labels`` (as
    :func:`legend_label` wraps them). One row holds ~130 characters across the 8-inch
    figure (each entry's key and gap ~5 more): longer, three ~60-character variant labels
    side by side ran off both edges. Past one row the legend takes two columns, or one
    where a label is too long for half the width; each further row or wrapped line adds
    height."""
    lines = [legend_label(x).split("\n") for x in labels]
    n = len(labels)
    if all(len(ls) == 1 for ls in lines) and sum(len(ls[0]) + 5 for ls in lines) <= 130:
        return None, 0.0
    columns = 2 if max(len(line) for ls in lines for line in ls) <= 60 else 1
    rows = sum(max(len(ls) for ls in lines[i:i + columns]) for i in range(0, n, columns))
    return columns, 0.22 * rows


def figures_dir() -> Path:
    return results_dir() / "figures"


def label_order(fd: FigureData) -> list[str]:
    """The legend order of ``fd``'s labels: the experiment's variants first."""
    raw = fd.raw
    return list(dict.fromkeys(
        [raw.loc[raw.variant == v, "label"].iloc[0] for v in fd.variant_order
         if (raw.variant == v).any()] + list(raw["label"].unique())))


def write_figure(fd: FigureData, stem: str, out_dir: Path | None = None,
                 below: object = None) -> list[Path]:
    """Save ``fd`` as ``<stem>.png`` and ``<stem>.pdf`` (with the plotnine plot ``below``
    stacked under the return curve when given); returns the paths."""
    if fd.raw.empty:
        raise ValueError(
            f"{stem}: no episodes in the database to draw"
            + (f" (missing: {'; '.join(fd.missing)})" if fd.missing else "")
        )
    out_dir = out_dir or figures_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    plot = draw(fd)
    if below is not None:
        import plotnine as p9
        from plotnine.composition import Stack

        # one legend, under the lower panel (same labels and colours); the composition takes
        # its size from its plots' themes: room for both panels and that legend
        plot += p9.theme(legend_position="none")
        height = (7 if fd.stacked else 4.5) + 3.6 + legend_layout(label_order(fd))[1]
        plot = Stack([plot, below]) & p9.theme(figure_size=(8, height))  # type: ignore[list-item]
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.pdf"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # plotnine's "saving ..." chatter
        for p in paths:
            plot.save(p, dpi=150, verbose=False)
    return paths
