"""``torcs-lab evaluate`` and ``torcs-lab baseline``: trained policies and TORCS's own robots."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from torcs_lab.cli.console import make_console

console = make_console()


def _split(value: str | None, what: str) -> list[str]:
    if value is None:
        return []
    items = [v.strip() for v in value.split(",") if v.strip()]
    if not items:
        raise typer.BadParameter(f"{what}: give a comma-separated list, e.g. g-track-1,forza")
    return items


def _check_tracks(names: list[str]) -> list[str]:
    from torcs_lab.torcs.tracks import UnknownTrackError, find_track

    try:
        return [find_track(n).name for n in names]
    except UnknownTrackError as e:
        raise typer.BadParameter(str(e), param_hint="--tracks") from None


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def evaluate(
    run: str = typer.Argument(..., help="The run to evaluate, as the CLI names it (run12)."),
    tracks: str | None = typer.Option(
        None, "--tracks", help="Comma-separated tracks (default: the run's eval_tracks, "
        "its held-out tracks)."),
    laps: int | None = typer.Option(None, "--laps", min=1,
                                    help="Laps per track (default: the run's eval_laps)."),
    checkpoint: str = typer.Option("latest", "--checkpoint",
                                   help="latest, best, or the path of an agent file."),
    keep_going: bool = typer.Option(
        False, "--keep-going", help="Do not stop at the first off-road moment: count the "
        "excursions and drive on until the laps are done, the car turns around or stalls."),
    device: str = typer.Option("cpu", "--device", help="cpu, cuda or auto."),
    figure: bool = typer.Option(True, "--figure/--no-figure",
                                help="Redraw results/figures/eval-<experiment>.png "
                                "(eval-<experiment>-laps.png with --metric laps)."),
    metric: str = typer.Option("distance", "--metric",
                               help="What the figure shows per track and variant: distance "
                               "(before leaving the road) or laps."),
    db: str | None = typer.Option(None, "--db", help="Database URL (default: $TORCS_LAB_DB "
                                  "or sqlite:///results/torcs-lab.db)."),
) -> None:
    """Drive a run's deterministic policy (no exploration noise) on each track.

    Each drive lasts the given laps or ends when the car leaves the road
    (|trackPos| > 1), turns around, stalls or runs past the race engine's
    lap-time limit. Laps completed, distance before the first off-road moment,
    lap times, off-road count and damage go to the evaluations table. Lap times
    are also shown as a ratio to the best built-in robot's lap on the same track
    in the same car (`torcs-lab baseline` fills that table).
    """
    from rich.progress import Progress

    from torcs_lab import db as dbapi
    from torcs_lab.paths import results_dir
    from torcs_lab.training.checkpoints import resolve_checkpoint
    from torcs_lab.training.evaluate import evaluate_checkpoint, evaluation_figure

    metrics = {"distance": "distance_before_offroad_m", "laps": "laps"}
    if metric not in metrics:
        raise typer.BadParameter(f"{metric!r}; allowed: distance, laps", param_hint="--metric")
    engine = dbapi.open_engine(db)
    try:
        info = dbapi.get_run(engine, run)
    except (ValueError, LookupError) as e:
        raise typer.BadParameter(str(e), param_hint="RUN") from None
    names = _split(tracks, "--tracks") if tracks is not None else list(info.config.eval_tracks)
    if not names:
        raise typer.BadParameter(f"{info.name} has no eval_tracks in its config; name the "
                                 "tracks with --tracks a,b,c", param_hint="--tracks")
    names = _check_tracks(names)
    n_laps = laps or info.config.eval_laps
    try:
        path = resolve_checkpoint(info.checkpoint_dir, checkpoint)
    except (ValueError, FileNotFoundError) as e:
        raise typer.BadParameter(str(e), param_hint="--checkpoint") from None

    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"evaluating {info.name}", total=len(names))

        def done(r: object) -> None:
            progress.advance(task)

        results = evaluate_checkpoint(info.config, path, names, n_laps, device=device,
                                      keep_going=keep_going, on_track_done=done)
    for r in results:
        dbapi.record_evaluation(engine, info.id, r.record)

    table = Table(title=f"{info.name} ({info.experiment}/{info.variant}, seed {info.seed}) "
                  f"checkpoint {path.name}, {n_laps} lap(s)")
    table.caption = ("on-road m: distance raced before first leaving the road; "
                     "x robot: best lap / best built-in robot lap (same car)")
    for col in ("track", "laps", "on-road m", "best lap s", "x robot", "off", "dmg", "end"):
        table.add_column(col, justify="left" if col in ("track", "end") else "right",
                         no_wrap=col in ("track", "end"))
    for res in results:
        r = res.record
        ratio = "-"
        best = r.best_lap_s
        ref = dbapi.best_baseline_lap(engine, r.track, info.config.car)
        if best is not None and ref is not None:
            ratio = f"{best / ref[1]:.2f} ({ref[0]})"
        table.add_row(r.track, str(r.laps), f"{r.distance_before_offroad_m:.0f}", _fmt(best),
                      ratio, str(r.offroad_count), f"{r.damage:.0f}", res.end)
    console.print(table)
    if figure:
        runs = dbapi.list_runs(engine, experiment=info.experiment)
        frame = dbapi.evaluations_frame(engine, [x.id for x in runs])
        suffix = "" if metric == "distance" else f"-{metric}"
        out = results_dir() / "figures" / f"eval-{info.experiment}{suffix}.png"
        evaluation_figure(frame, out, metric=metrics[metric],
                          title=f"{info.experiment}: deterministic evaluation")
        console.print(f"figure: {out}")


def baseline(
    driver: str = typer.Option(..., "--driver", help="Built-in robot module(s), comma-"
                               "separated: berniw, inferno, bt, olethros, damned, ..."),
    tracks: str = typer.Option(..., "--tracks", help="Comma-separated tracks."),
    laps: int = typer.Option(2, "--laps", min=1, help="Laps per race (standing start)."),
    car: str = typer.Option("car1-trb1", "--car", help="The car to drive (the agent's "
                            "default is car1-trb1)."),
    own_car: bool = typer.Option(False, "--own-car", help="Let each robot drive its own "
                                 "default car instead."),
    idx: int | None = typer.Option(None, "--idx", help="A specific driver index of the "
                                   "robot module (default: the one that drives --car)."),
    no_swap: bool = typer.Option(False, "--no-swap", help="Fail instead of putting a robot "
                                 "into --car when none of its drivers uses that car."),
    keep: Path | None = typer.Option(None, "--keep", help="Keep each race's LOCALDIR "
                                     "(race file, results XML) under this folder."),
    db: str | None = typer.Option(None, "--db", help="Database URL (default: $TORCS_LAB_DB "
                                  "or sqlite:///results/torcs-lab.db)."),
) -> None:
    """Race TORCS's own robots alone on each track; store their lap times.

    Runs torcs-bin in console mode with a race file naming the robot module and
    driver index. The robot drives --car with the driver index that uses it;
    when it has none (damned, sparkle) a private copy of its driver file puts
    its first driver into --car. The stored car is the one the results file
    reports.
    """
    from rich.progress import Progress

    from torcs_lab import db as dbapi
    from torcs_lab.training.baseline import BaselineError, builtin_robots, run_baseline

    modules = _split(driver, "--driver")
    robots = builtin_robots()
    bad = [m for m in modules if m not in robots]
    if bad:
        raise typer.BadParameter(f"unknown built-in driver(s) {', '.join(bad)}; installed "
                                 f"robots: {', '.join(robots)}", param_hint="--driver")
    names = _check_tracks(_split(tracks, "--tracks"))
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    engine = dbapi.open_engine(db)
    table = Table(title=f"built-in robots, {laps} lap(s)")
    for col in ("driver", "idx", "track", "car", "laps", "best lap s", "lap times s", "pen. s"):
        table.add_column(col, justify="left" if col in ("driver", "track", "car", "lap times s")
                         else "right", no_wrap=col in ("driver", "track", "car"))
    table.caption = ("* the robot has no driver in this car: its first driver was put in it; "
                     "pen.: penalty time the race engine added")
    failures = []
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("racing", total=len(modules) * len(names))
        for m in modules:
            for t in names:
                try:
                    r = run_baseline(m, t, laps, None if own_car else car,
                                     swap_car=not no_swap, idx=idx, keep_dir=keep)
                except (BaselineError, ValueError) as e:
                    failures.append(str(e))
                    progress.advance(task)
                    continue
                dbapi.record_baseline(engine, driver=m, track=r.track, car=r.car,
                                      laps=r.laps, lap_times_s=r.lap_times_s,
                                      best_lap_s=r.best_lap_s)
                table.add_row(m, str(r.idx), r.track, r.car + ("*" if r.car_swapped else ""),
                              str(r.laps), _fmt(r.best_lap_s),
                              " ".join(f"{x:.2f}" for x in r.lap_times_s),
                              _fmt(r.extra.get("penalty_s") or None, ".1f"))
                progress.advance(task)
    console.print(table)
    for f in failures:
        console.print(f"[red]failed:[/red] {f}")
    if failures:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
    app.command("baseline")(baseline)
