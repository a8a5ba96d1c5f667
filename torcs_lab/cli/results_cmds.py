"""``torcs-lab runs``, ``show``, ``compare``, ``report`` and ``export``: reading results.

The summaries and figures come from ``torcs_lab.plots``; which experiment draws which
figure and which runs it lacks is ``torcs_lab.plots.selection``'s call. These commands
only print. plotnine is imported only where a figure is drawn.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, Literal

import typer

from torcs_lab.cli.options import (
    RunStatus,
    console,
    db_option,
    experiments_option,
    fail,
    fmt,
    load_experiments_file,
    metres,
    open_db,
    open_reader,
    parse_seeds,
    run_argument,
    run_id,
    warn,
    when,
)
from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.plots.specs import FIGURES, ExportFormat, XAxis

Figure = Literal[tuple(FIGURES)]  # type: ignore[valid-type]  # the choice 3|4|5|6|7
LAST_HELP = "Episodes in the smoothed return (the mean return of the last N episodes)."
WINDOW_HELP = "Rolling-mean window in episodes."
SMOOTHED = SMOOTHING_EPISODES


def _table(title: str, columns: list[str]) -> Any:
    from rich.table import Table

    t = Table(title=title)
    for c in columns:
        t.add_column(c, overflow="fold")
    return t


def runs_cmd(
    experiment: str = typer.Option(
        None, "--experiment", "-e", metavar="NAME", help="Only this experiment."
    ),
    status: RunStatus | None = typer.Option(None, "--status", "-s", help="Only this status."),
    db: str = db_option(),
) -> None:
    """List runs: status, progress, episodes, last and smoothed return.

    The smoothed return is the mean return of the run's last 20 episodes, as everywhere
    in torcs-lab. Reads the runs table only: as fast at a million episodes as at ten.
    """
    from torcs_lab.experiments.workers import display_status

    runs = open_reader(db).list_runs(experiment=experiment, status=status)
    notes = any(r.note for r in runs)
    cols = ["run", "experiment", "variant", "seed", "status", "steps", "episodes",
            "last return", f"smoothed ({SMOOTHED})", "config"]
    t = _table("runs", cols + (["note"] if notes else []))
    style = {"done": "green", "failed": "red", "running": "cyan", "cancelled": "yellow",
             "stale": "magenta"}
    for r in runs:
        # "stale": marked running, but its worker is gone (`run --resume` continues it)
        shown = display_status(r.status, r.worker_id, r.started, r.heartbeat)
        st = style.get(shown, "white")
        t.add_row(
            r.name,
            r.experiment,
            r.variant,
            str(r.seed),
            f"[{st}]{shown}[/{st}]",
            f"{r.steps_done:,}/{r.steps:,}",
            str(r.n_episodes),
            fmt(r.last_return),
            fmt(r.smoothed_return),
            r.config_hash[:8],
            *([r.note or ""] if notes else []),
        )
    console.print(t)
    if not runs:
        console.print("no runs" + (" matching the filters" if experiment or status else ""))


def show_cmd(
    run: str = run_argument(),
    last: int = typer.Option(SMOOTHED, "--last", min=1, help=LAST_HELP),
    db: str = db_option(),
) -> None:
    """A run's resolved config, summary, evaluations and a sparkline of its episode returns.

    Reads the run's row and a few aggregates, not its episodes: instant at any size.
    """
    from torcs_lab.db.runinfo import RunNotFoundError
    from torcs_lab.plots.summary import sparkline, summarize_run

    reads = open_reader(db)
    try:
        s = summarize_run(reads, run_id(run), last_n=last)
    except RunNotFoundError as e:
        raise fail(str(e)) from e
    i = s.info
    console.print(
        f"[bold]{i.name}[/bold]  {i.experiment} / {i.variant} / seed {i.seed}  "
        f"status [bold]{i.status}[/bold]  config {i.config_hash}"
    )
    if i.note:
        console.print(f"note: {i.note}")
    console.print(
        f"created {when(i.created)}  started {when(i.started)}  "
        f"finished {when(i.finished)}  host {i.host or '-'}  "
        f"worker {i.worker_id or '-'}  attempts {i.attempts}"
    )
    console.print(
        f"git {i.git_commit or '-'}{' (dirty)' if i.git_dirty else ''}  "
        f"checkpoints {i.checkpoint_dir or '-'}"
    )
    console.print(
        f"steps {s.steps:,}/{i.steps:,}  episodes {s.episodes}  final return "
        f"{fmt(s.final_return)}  best {fmt(s.best_return)}  smoothed (last "
        f"{s.last_n}) {fmt(s.smoothed_return)}  wall {s.wall_s:,.0f} s"
    )
    if i.config_data.get("random_start"):  # simulator steps outside the budget: say them
        lead = reads.lead_in_steps(i.id)
        head = f"lead-ins (random_start {i.config_data['random_start']}): "
        unknown = f"{lead.unknown:,} episodes recorded before torcs-lab kept the count"
        if lead.unknown and not lead.steps:
            console.print(f"{head}not counted ({unknown})")
        else:
            console.print(f"{head}{lead.steps:,} simulator steps in {lead.episodes:,} "
                          "episodes, outside the step budget"
                          + (f"; {unknown}" if lead.unknown else ""))
    limits = _speed_limits(reads, i)
    if limits:
        shown = [f"{_kmh(v)} from step {at:,}" for at, v in limits]
        if len(shown) > SPEED_LIMIT_CHANGES_SHOWN:  # an earned limit may change often
            n = SPEED_LIMIT_CHANGES_SHOWN // 2
            shown = [*shown[:n], f"... ({len(shown) - 2 * n} more changes)", *shown[-n:]]
        console.print(f"speed limit ({_limit_kind(i.config_data)}): " + ", ".join(shown))
    for track, lap in s.best_laps.items():
        ratio = s.baseline_ratio.get(track)
        extra = f" ({ratio[1]:.2f}x {ratio[0]})" if ratio else ""
        console.print(f"best lap {track}: {lap:.2f} s{extra}")
    if s.returns:
        console.print(f"returns  {sparkline(s.returns)}")
    _print_periodic_evaluations(reads, i, limits)
    if i.error:
        console.print(f"[red]error:[/red] {i.error}", highlight=False)
    # the config as stored when the run was queued (every knob resolved then; knobs added
    # to torcs-lab since are at their defaults and left out, as in the config hash)
    console.print("[bold]resolved config[/bold]")
    console.print_json(json.dumps(i.config_data))


SPEED_LIMIT_CHANGES_SHOWN = 12
"""``show`` prints a run's first and last this many / 2 speed-limit changes."""


def _kmh(v: float | None) -> str:
    return "none" if v is None else f"{v:g} km/h"


def _limit_kind(config: dict[str, Any]) -> str:
    limit = config.get("speed_limit_kmh")
    return limit.get("kind", "schedule") if isinstance(limit, dict) else "constant"


def _speed_limits(reads: Any, info: Any) -> list[tuple[int, float | None]]:
    """A limited run's speed limit as it changed, ``(global_step, km/h)``: as its episodes
    recorded it, or from its schedule for episodes recorded before they did (migration
    0008); [] for a run without a limit."""
    if info.config_data.get("speed_limit_kmh") is None:
        return []
    from torcs_lab.common.summaries import limit_changes

    rows = reads.speed_limits(info.id)
    if any(v is None for _, _, v in rows):
        from torcs_lab.common.config import EarnedSpeedLimit, RunConfig

        config = RunConfig.model_validate(info.config_data)
        if not isinstance(config.speed_limit_kmh, EarnedSpeedLimit):  # (earned: unknowable)
            rows = [(k, at, config.speed_limit_at(k, at) if v is None else v)
                    for k, at, v in rows]
    return limit_changes([(at, v) for _, at, v in rows if v is not None])


def _print_periodic_evaluations(reads: Any, info: Any,
                                limits: list[tuple[int, float | None]]) -> None:
    """One line per evaluation point: tracks lapped and metres before leaving the road
    (and the speed limit it drove under, from the run's ``limits`` changes: ``_speed_limits``)."""
    evals = [e for e in reads.evaluations_of(info.id) if e.step is not None]
    if not evals:
        return
    config = info.config_data  # (eval_tracks, tracks, eval_laps: in every stored config)
    held, train = set(config["eval_tracks"]), set(config["tracks"])
    console.print("[bold]evaluations during training[/bold] (deterministic policy, "
                  f"{config['eval_laps']} lap(s) per track)")
    for step in sorted({e.step for e in evals}):
        parts = []
        for name, tracks in (("held-out", held), ("training", train)):
            at = [e for e in evals if e.step == step and e.track in tracks]
            if at:
                lapped = sum(e.laps >= 1 for e in at)
                mean_m = sum(e.distance_before_offroad_m for e in at) / len(at)
                parts.append(f"{name} {lapped}/{len(at)} lapped, {metres(mean_m)} m")
        under = [v for at, v in limits if at < step]  # the last training episode's limit
        if under:
            parts.append(f"under {_kmh(under[-1])}")
        console.print(f"  step {step:>9,}: " + "; ".join(parts))


def _distinct_runs(refs: list[str]) -> list[int]:
    """The run ids of ``refs`` in order, each once (a repeat is noted); at least two."""
    ids = [run_id(r) for r in refs]
    distinct = list(dict.fromkeys(ids))
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        console.print(
            "note: " + ", ".join(f"run{i}" for i in repeated) + " given more than once; "
            "each run is compared once"
        )
    if len(distinct) < 2:
        only = f"run{distinct[0]}" if distinct else "RUN"
        raise fail(f"compare needs two different runs; for one run use `torcs-lab show {only}`")
    return distinct


def compare_cmd(
    runs: list[str] = typer.Argument(
        ...,
        metavar="RUN",
        help="Two or more different runs, e.g. run3 run4 (a run named twice counts once).",
        show_default=False,
    ),
    last: int = typer.Option(SMOOTHED, "--last", min=1, help=LAST_HELP),
    threshold: float = typer.Option(
        None,
        "--threshold",
        help="Report the steps at which the rolling-mean return first reaches this value.",
    ),
    window: int = typer.Option(SMOOTHED, "--window", min=1, help=WINDOW_HELP),
    x: XAxis = typer.Option("steps", "--x", help="x axis of the overlay plot."),
    out: Path = typer.Option(
        None,
        "--out",
        metavar="STEM",
        help="Overlay plot file stem (default results/figures/compare-<runs>).",
    ),
    db: str = db_option(),
) -> None:
    """Compare two or more runs side by side, and write an overlay plot of their returns.

    A run named more than once is compared once (with a note); fewer than two different
    runs is an error (`torcs-lab show RUN` shows one run).
    """
    from torcs_lab.db import RunNotFoundError
    from torcs_lab.plots.figures import compare_data, figures_dir, write_figure
    from torcs_lab.plots.summary import summarize_run

    ids = _distinct_runs(runs)
    engine = open_db(db, write=False)
    try:
        sums = [
            summarize_run(engine, i, last_n=last, threshold=threshold, window=window) for i in ids
        ]
    except RunNotFoundError as e:
        raise fail(str(e)) from e
    t = _table("compare", [
        "run", "experiment/variant", "seed", "status", "episodes", "steps", "final", "best",
        f"smoothed ({last})", "steps to " + (fmt(threshold) if threshold is not None else
                                            "threshold"), "best laps", "wall s",
    ])
    for s in sums:
        laps = []
        for track, lap in s.best_laps.items():
            ratio = s.baseline_ratio.get(track)
            laps.append(f"{track} {lap:.2f}s" + (f" ({ratio[1]:.2f}x robot)" if ratio else ""))
        t.add_row(
            s.info.name,
            f"{s.info.experiment}/{s.info.variant}",
            str(s.info.seed),
            s.info.status,
            str(s.episodes),
            f"{s.steps:,}",
            fmt(s.final_return),
            fmt(s.best_return),
            fmt(s.smoothed_return),
            "-" if s.steps_to_threshold is None else f"{s.steps_to_threshold:,}",
            "\n".join(laps) or "-",
            f"{s.wall_s:,.0f}",
        )
    console.print(t)
    fd = compare_data(engine, ids, x=x, window=window)
    if fd.raw.empty:
        console.print("no episodes yet: no overlay plot")
        return
    stem = out or figures_dir() / ("compare-" + "-".join(f"run{i}" for i in ids))
    paths = write_figure(fd, stem.name, stem.parent)
    console.print("overlay: " + ", ".join(str(p) for p in paths))


def _print_evaluations(engine: Any, run_ids: list[int], stem: str) -> None:
    """The evaluations table of the runs behind figure ``stem``."""
    from torcs_lab.db import evaluations_frame

    ev = evaluations_frame(engine, run_ids)
    if ev.empty:
        console.print(f"{stem}: no evaluations recorded (torcs-lab evaluate RUN)")
        return
    # periodic evaluations: only each run's last point (the curve is in the figure)
    periodic = ev["step"].notna()
    last = ev[periodic].groupby("run_id")["step"].transform("max")
    ev = ev[~periodic | (ev["step"] == last.reindex(ev.index))]
    t = _table(f"{stem}: evaluations", ["run", "variant", "seed", "track", "laps",
                                        "m before off-road", "best lap s", "off-road",
                                        "damage", "checkpoint"])
    if periodic.any():
        t.caption = "evaluations during training: each run's last point (the figure has all)"
    for r in ev.itertuples():
        t.add_row(
            f"run{r.run_id}",
            r.variant,
            str(r.seed),
            r.track,
            str(r.laps),
            metres(r.distance_before_offroad_m),
            fmt(r.best_lap_s, ".2f"),
            str(r.offroad_count),
            f"{r.damage:.0f}",
            Path(r.checkpoint).name,
        )
    console.print(t)


def report_cmd(
    figure: Figure | None = typer.Option(None, "--figure", "-f", help="The paper's figure."),
    all_: bool = typer.Option(False, "--all", help="Every figure of the paper (3-7)."),
    experiment: str = typer.Option(
        None,
        "--experiment",
        "-e",
        metavar="NAME",
        help="The figure of any experiment (e.g. quickstart).",
    ),
    x: XAxis = typer.Option("steps", "--x", help="x axis."),
    window: int = typer.Option(SMOOTHED, "--window", min=1, help=WINDOW_HELP),
    out_dir: Path = typer.Option(
        None, "--out-dir", metavar="DIR", help="Where PNG/PDF go (default results/figures)."
    ),
    variants: list[str] = typer.Option(
        None, "--variant", "-v", metavar="VARIANT",
        help="Draw only this variant (repeat for several; in the order given). With "
             "--experiment or --figure."),
    name: str = typer.Option(
        None, "--name", metavar="STEM",
        help="The files' name without extension (default: figureN or the experiment's "
             "name; with --variant give one, e.g. beyond-ablation, to keep the full figure)."),
    steps: int = typer.Option(
        None, "--steps", min=1, metavar="N",
        help="Only runs of this step budget (default: the newest run of each variant and "
             "seed, whatever its budget)."),
    seeds: str = typer.Option(
        None, "--seeds", metavar="SEEDS",
        help="Only runs of these seeds, e.g. 0,1,2 (default: every seed), so that variants "
             "with more seeds than others are drawn over the same ones."),
    experiments: Path = experiments_option(),
    db: str = db_option(),
) -> None:
    """Draw figures (PNG + PDF) from the results, and print the runs' evaluation tables.

    Give exactly one of --figure, --all or --experiment. The experiments file's
    `figure = N` decides which experiment draws figure N. A figure whose experiment lacks
    runs says which (a warning here, a note in the figure).
    """
    from torcs_lab.plots.report import figure_for
    from torcs_lab.plots.selection import select_figures

    if sum([figure is not None, all_, experiment is not None]) != 1:
        raise fail("give exactly one of --figure N, --all, --experiment EXP")
    if all_ and (variants or name):
        raise fail("--variant and --name draw one figure: give --figure N or --experiment EXP")
    if name is not None and (not name.strip() or "/" in name or name.startswith(".")):
        raise fail(f"--name {name!r}: a file name without folders or extension, e.g. "
                   "beyond-ablation")
    seed_list = parse_seeds(seeds)
    outlines = None
    if experiments.exists():
        outlines = load_experiments_file(experiments, check_tracks=False).outlines()
    targets = select_figures(outlines, figure=figure, all_figures=all_, experiment=experiment)
    engine = open_db(db, write=False)
    failures = 0
    for target in targets:
        if outlines is not None and target.outline is None:
            warn(f"{experiments} has no experiment {target.experiment!r}; "
                 "cannot tell which runs are missing")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rep = figure_for(engine, target.experiment, outline=target.outline,
                                 figure=target.figure, x=x, window=window, out_dir=out_dir,
                                 variants=variants or None, name=name, steps=steps,
                                 seeds=seed_list)
        except ValueError as ex:
            warn(str(ex))
            failures += 1
            continue
        for m in rep.data.missing:
            warn(f"{rep.stem}: missing run {m}")
        console.print(f"{rep.stem}: " + ", ".join(str(p) for p in rep.paths))
        _print_evaluations(engine, rep.run_ids, rep.stem)
    if failures == len(targets):
        raise typer.Exit(1)


def export_cmd(
    run: str = run_argument(),
    format: ExportFormat = typer.Option("csv", "--format", help="File format."),
    out: Path = typer.Option(
        None, "--out", metavar="FILE", help="Output file (default results/exports/<run>.<format>)."
    ),
    db: str = db_option(),
) -> None:
    """Export a run's episodes (one row each) as CSV or Parquet."""
    from torcs_lab.db import RunNotFoundError
    from torcs_lab.plots.report import export_run

    try:
        path = export_run(open_db(db, write=False), run_id(run), format, out)
    except RunNotFoundError as e:
        raise fail(str(e)) from e
    console.print(f"wrote {path}")


def claims_cmd(
    as_json: bool = typer.Option(False, "--json", help="Per-run metrics and claim results "
                                 "as JSON instead of the Markdown tables."),
    db: str = db_option(),
) -> None:
    """Check the paper's claims against the finished runs: per-run metrics, and per claim
    the values of both variants over seeds, the difference with a 95 % bootstrap interval
    over seeds and a verdict (held, not held, not decidable, no data).

    The metrics and the verdict rules are documented in `torcs_lab/plots/claims.py` and
    `results/README.md`.
    """
    from torcs_lab.plots.claims import CLAIMS, check_claim, claims_markdown, run_metrics

    engine = open_db(db, write=False)
    metrics = run_metrics(engine)
    results = [check_claim(c, metrics) for c in CLAIMS]
    if as_json:
        print(json.dumps({
            "runs": json.loads(metrics.to_json(orient="records")),
            "claims": [{"key": r.claim.key, "claim": r.claim.text, "metric": r.claim.metric,
                        "a": "/".join(r.claim.a), "b": "/".join(r.claim.b),
                        "a_values": r.a_values, "b_values": r.b_values, "diff": r.diff,
                        "ci95": [r.lo, r.hi], "verdict": r.verdict, "why": r.why}
                       for r in results]}, indent=1))
        return
    cols = ["run", "experiment", "variant", "seed", "final_return", "reward_per_step",
            "steps_to_speed", "heldout_laps", "heldout_distance_m", "train_laps", "learned"]
    shown = metrics[cols] if not metrics.empty else metrics
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for row in shown.itertuples(index=False):
        print("| " + " | ".join("-" if v is None or v != v else
                                (f"{v:,.1f}" if isinstance(v, float) else str(v))
                                for v in row) + " |")
    print()
    print(claims_markdown(results))


def scorecard_cmd(
    experiment_names: list[str] = typer.Argument(
        ..., metavar="EXPERIMENT...", help="Experiments whose variants make the rows."),
    as_json: bool = typer.Option(False, "--json", help="The rows as JSON instead of Markdown."),
    pick: str = typer.Option(
        "final", "--pick", metavar="final|train-best|train-fastest",
        help="Which agent of each seed: the final one; train-best, the one at the "
        "evaluation mark that drove the training tracks best (the eval-best checkpoint); "
        "or train-fastest, of the marks whose agent laps at least 60 % of the training "
        "tracks, the one with the fastest median lap there. Both picks are chosen without "
        "looking at the held-out tracks."),
    variants: list[str] = typer.Option(
        None, "--variant", "-v", metavar="VARIANT",
        help="Only this variant's rows (repeat for several; in the order given), e.g. a "
             "recipe and its ablation."),
    steps: int = typer.Option(
        None, "--steps", min=1, metavar="N",
        help="Only runs of this step budget (default: every budget, a row each)."),
    seeds: str = typer.Option(
        None, "--seeds", metavar="SEEDS",
        help="Only runs of these seeds, e.g. 3,4,5 (default: every seed)."),
    experiments: Path = experiments_option(),
    db: str = db_option(),
) -> None:
    """How well each variant's agents drive, over its seeds: seeds whose agent laps
    at least 60 % of its training tracks, training and held-out tracks lapped, the median
    lap time over the best built-in robot's, and the steps to the first held-out lap.

    Read off the runs' periodic evaluations (`eval_every`) and the database's baselines
    (`torcs-lab baseline`); the definitions are in `torcs_lab/plots/scorecard.py`. The
    table of an ablation: `torcs-lab scorecard beyond`.
    """
    from torcs_lab.plots.scorecard import PICKS, scorecard, scorecard_json, scorecard_markdown

    if pick not in PICKS:
        raise fail(f"--pick {pick!r}: allowed: {', '.join(PICKS)}")
    labels: dict[tuple[str, str], str] = {}
    if experiments.exists():
        outlines = load_experiments_file(experiments, check_tracks=False).outlines()
        labels = {(name, v): label for name in experiment_names if name in outlines
                  for v, label in outlines[name].labels.items()}
    engine = open_db(db, write=False)
    try:
        rows = scorecard(engine, experiment_names, labels, pick=pick,  # type: ignore[arg-type]
                         variants=variants or None, steps=steps,
                         seeds=parse_seeds(seeds))
    except ValueError as e:
        raise fail(str(e)) from None
    if not rows:
        raise fail(f"no finished run of {', '.join(experiment_names)} in {db}")
    if as_json:
        print(json.dumps(scorecard_json(rows), indent=1))
        return
    print(scorecard_markdown(rows, pick))  # type: ignore[arg-type]


def register(app: typer.Typer) -> None:
    app.command("runs")(runs_cmd)
    app.command("claims")(claims_cmd)
    app.command("scorecard")(scorecard_cmd)
    app.command("show")(show_cmd)
    app.command("compare")(compare_cmd)
    app.command("report")(report_cmd)
    app.command("export")(export_cmd)
