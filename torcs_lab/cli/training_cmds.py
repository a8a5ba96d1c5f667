"""``torcs-lab evaluate`` and ``torcs-lab baseline``: trained policies and TORCS's own robots."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import typer

from torcs_lab.cli.options import (
    Device,
    check_track,
    console,
    db_option,
    device_option,
    fail,
    fmt,
    metres,
    open_db,
    run_argument,
    split_list,
)
from torcs_lab.training.checkpoints import LATEST, NAMED

Metric = Literal["distance", "laps"]
METRIC_COLUMNS = {"distance": "distance_before_offroad_m", "laps": "laps"}
TRACKS_EXAMPLE = "g-track-1,forza"


def _table(title: str) -> Any:
    from rich.table import Table

    return Table(title=title)


def evaluate(
    run: str = run_argument("The run to evaluate, as `torcs-lab runs` names it (run12)."),
    tracks: str | None = typer.Option(
        None, "--tracks", metavar="TRACKS", help="Comma-separated tracks (default: the run's "
        "eval_tracks, its held-out tracks)."),
    laps: int | None = typer.Option(None, "--laps", min=1,
                                    help="Laps per track (default: the run's eval_laps)."),
    checkpoint: str = typer.Option(LATEST, "--checkpoint", metavar=f"{'|'.join(NAMED)}|FILE",
                                   help=f"{', '.join(NAMED)}, or the path of an agent file."),
    keep_going: bool = typer.Option(
        False, "--keep-going", help="Do not stop at the first off-road moment: count the "
        "excursions and drive on until the laps are done, the car turns around or stalls."),
    device: Device = device_option("cpu"),
    figure: bool = typer.Option(True, "--figure/--no-figure",
                                help="Redraw results/figures/eval-<experiment>.png "
                                "(eval-<experiment>-laps.png with --metric laps)."),
    metric: Metric = typer.Option("distance", "--metric",
                                  help="What the figure shows per track and variant: distance "
                                  "(before leaving the road) or laps."),
    telemetry: bool = typer.Option(True, "--telemetry/--no-telemetry",
                                   help="Store each drive's telemetry (position, speed, "
                                   "inputs per step) for `torcs-lab lap`."),
    db: str | None = db_option(),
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
    from torcs_lab.experiments.folders import run_uid
    from torcs_lab.paths import results_dir
    from torcs_lab.training.checkpoints import CheckpointError
    from torcs_lab.training.evaluate import evaluate_checkpoint, evaluation_figure, run_checkpoint

    engine = open_db(db)
    try:
        info = dbapi.get_run(engine, run)
    except (ValueError, LookupError) as e:
        raise fail(str(e)) from None
    if tracks is not None:
        names = split_list(tracks, "--tracks", TRACKS_EXAMPLE)
    else:
        names = list(info.config.eval_tracks)
    if not names:
        raise fail(f"{info.name} has no eval_tracks in its config; name the tracks with "
                   f"--tracks {TRACKS_EXAMPLE}")
    names = [check_track(n, "--tracks") for n in names]
    n_laps = laps or info.config.eval_laps
    uid = run_uid(engine, info.id)
    try:  # the run's own, undamaged checkpoint, or one line saying what instead
        path = run_checkpoint(info.checkpoint_dir, checkpoint, run_uid=uid,
                              config_hash=info.config_hash, run_name=info.name)
    except CheckpointError as e:
        raise fail(f"--checkpoint: {e}") from None

    with Progress(console=console, transient=True) as progress:
        task = progress.add_task(f"evaluating {info.name}", total=len(names))

        def done(r: object) -> None:
            progress.advance(task)

        try:
            results = evaluate_checkpoint(info.config, path, names, n_laps, device=device,
                                          keep_going=keep_going, on_track_done=done,
                                          run_uid=uid, config_hash=info.config_hash,
                                          run_name=info.name, record=telemetry)
        except CheckpointError as e:
            raise fail(f"--checkpoint: {e}") from None
    from torcs_lab.training.laps import store_drive_telemetry

    for r in results:
        eid = dbapi.record_evaluation(engine, info.id, r.record)
        store_drive_telemetry(engine, r, driver=info.name, car=info.config.car,
                              hz=info.config.control_hz, evaluation_id=eid)

    table = _table(f"{info.name} ({info.experiment}/{info.variant}, seed {info.seed}) "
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
        table.add_row(r.track, str(r.laps), metres(r.distance_before_offroad_m, ".0f"),
                      fmt(best, ".2f"), ratio, str(r.offroad_count), f"{r.damage:.0f}", res.end)
    console.print(table)
    if figure:
        runs = dbapi.list_runs(engine, experiment=info.experiment)
        frame = dbapi.evaluations_frame(engine, [x.id for x in runs])
        suffix = "" if metric == "distance" else f"-{metric}"
        out = results_dir() / "figures" / f"eval-{info.experiment}{suffix}.png"
        evaluation_figure(frame, out, metric=METRIC_COLUMNS[metric],
                          title=f"{info.experiment}: deterministic evaluation")
        console.print(f"figure: {out}")


def baseline(
    driver: str = typer.Option(..., "--driver", metavar="ROBOTS", help="Built-in robot "
                               "module(s), comma-separated: berniw, inferno, bt, olethros, "
                               "damned, ..."),
    tracks: str = typer.Option(..., "--tracks", metavar="TRACKS",
                               help="Comma-separated tracks."),
    laps: int = typer.Option(2, "--laps", min=1, help="Laps per race (standing start)."),
    car: str = typer.Option("car1-trb1", "--car", metavar="CAR",
                            help="The car to drive (the agent's default is car1-trb1)."),
    own_car: bool = typer.Option(False, "--own-car", help="Let each robot drive its own "
                                 "default car instead."),
    idx: int | None = typer.Option(None, "--idx", help="A specific driver index of the "
                                   "robot module (default: the one that drives --car)."),
    no_swap: bool = typer.Option(False, "--no-swap", help="Fail instead of putting a robot "
                                 "into --car when none of its drivers uses that car."),
    keep: Path | None = typer.Option(None, "--keep", metavar="DIR",
                                     help="Keep each race's LOCALDIR (race file, results "
                                     "XML) under this folder."),
    telemetry: bool = typer.Option(True, "--telemetry/--no-telemetry",
                                   help="Record and store each robot's drive (position, "
                                   "speed, inputs per robot tick) for `torcs-lab lap`."),
    db: str | None = db_option(),
) -> None:
    """Race TORCS's own robots alone on each track; store their lap times.

    Runs torcs-bin in console mode with a race file naming the robot module and
    driver index. The robot drives --car with the driver index that uses it;
    when it has none (damned, sparkle) a private copy of its driver file puts
    its first driver into --car. The stored car is the one the results file
    reports. With --telemetry (the default) a passive torcslab car records the
    robot's car every robot tick and leaves the race before the start; the
    robot's lap times are the same as alone.
    """
    from rich.progress import Progress

    from torcs_lab import db as dbapi
    from torcs_lab.training.baseline import BaselineError, builtin_robots, run_baseline

    modules = split_list(driver, "--driver", "berniw,inferno")
    robots = builtin_robots()
    bad = [m for m in modules if m not in robots]
    if bad:
        raise fail(f"--driver: unknown built-in driver(s) {', '.join(bad)}; installed "
                   f"robots: {', '.join(robots)}")
    names = [check_track(t, "--tracks") for t in split_list(tracks, "--tracks", TRACKS_EXAMPLE)]
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    engine = open_db(db)
    table = _table(f"built-in robots, {laps} lap(s)")
    for col in ("driver", "idx", "track", "car", "laps", "best lap s", "lap times s", "pen. s"):
        table.add_column(col, justify="left" if col in ("driver", "track", "car", "lap times s")
                         else "right", no_wrap=col in ("driver", "track", "car"))
    failures = []
    starred = penalised = False
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("racing", total=len(modules) * len(names))
        for m in modules:
            for t in names:
                try:
                    r = run_baseline(m, t, laps, None if own_car else car,
                                     swap_car=not no_swap, idx=idx, keep_dir=keep,
                                     record=telemetry)
                except (BaselineError, ValueError) as e:
                    failures.append(str(e))
                    progress.advance(task)
                    continue
                bid = dbapi.record_baseline(engine, driver=m, track=r.track, car=r.car,
                                            laps=r.laps, lap_times_s=r.lap_times_s,
                                            best_lap_s=r.best_lap_s)
                if r.telemetry is not None:
                    from torcs_lab.common.control import ROBOT_HZ
                    from torcs_lab.db.telemetry import store_telemetry

                    store_telemetry(engine, r.telemetry, driver=m, track=r.track, car=r.car,
                                    hz=ROBOT_HZ, baseline_id=bid)
                starred = starred or r.car_swapped
                penalised = penalised or bool(r.extra.get("penalty_s"))
                table.add_row(m, str(r.idx), r.track, r.car + ("*" if r.car_swapped else ""),
                              str(r.laps), fmt(r.best_lap_s, ".2f"),
                              " ".join(f"{x:.2f}" for x in r.lap_times_s),
                              fmt(r.extra.get("penalty_s") or None, ".1f"))
                progress.advance(task)
    notes = (["* the robot has no driver in this car: its first driver was put in it"]
             if starred else []) + (["pen.: penalty time the race engine added"]
                                    if penalised else [])
    table.caption = "; ".join(notes) or None
    console.print(table)
    for f in failures:
        console.print(f"[red]failed:[/red] {f}")
    if failures:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
    app.command("baseline")(baseline)
