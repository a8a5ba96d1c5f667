"""``torcs-lab lap``: one lap on the track map and against distance, beside another driver's."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from torcs_lab.cli.options import (
    Device,
    check_track,
    console,
    db_option,
    device_option,
    fail,
    open_db,
)
from torcs_lab.training.checkpoints import LATEST, NAMED

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
ANIMATION_SUFFIXES = (".mp4", ".gif")


def _size(path: Path) -> str:
    n = path.stat().st_size
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.0f} KB"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in name)


def lap(
    run: str | None = typer.Option(None, "--run", metavar="RUN", help="The run whose lap to "
                                   "draw (run12): its stored telemetry from `evaluate` on "
                                   "--track, else its --checkpoint driven now."),
    agent: Path | None = typer.Option(None, "--agent", metavar="FILE", help="An agent file "
                                      "(torcs_lab.training.agent_file), driven now."),
    experiment: str | None = typer.Option(None, "-e", "--experiment", metavar="NAME",
                                          help="Instead of --run: the newest finished run "
                                          "of this experiment (e.g. quickstart)."),
    track: str = typer.Option(..., "--track", metavar="TRACK", help="The track."),
    vs: str | None = typer.Option(None, "--vs", metavar="ROBOT|RUN", help="The other driver: "
                                  "a built-in robot (berniw, inferno, ...; raced now and "
                                  "stored when its telemetry is not in the database) or a "
                                  "run."),
    lap_no: int = typer.Option(1, "--lap", min=1, metavar="N",
                               help="Which lap (1: from the standing start, for both "
                               "drivers)."),
    out: Path | None = typer.Option(None, "-o", "--out", metavar="FILE.png|pdf",
                                    help="The figure (default results/figures/lap-<driver>-"
                                    "<track>[-vs-<other>].png)."),
    animate: Path | None = typer.Option(None, "--animate", metavar="FILE.mp4|gif",
                                        help="Also write an animation of the lap: the car, "
                                        "the other driver as a ghost."),
    speedup: float = typer.Option(4.0, "--speedup", min=0.25, max=64.0, metavar="X",
                                  help="Animation: simulated seconds per video second."),
    checkpoint: str = typer.Option(LATEST, "--checkpoint", metavar=f"{'|'.join(NAMED)}|FILE",
                                   help="--run / --vs RUN: the checkpoint to drive when no "
                                   "telemetry is stored."),
    fresh: bool = typer.Option(False, "--fresh", help="Drive runs now even when their "
                               "telemetry is stored."),
    device: Device = device_option("cpu"),
    db: str | None = db_option(),
) -> None:
    """Draw one lap as a race engineer would: the line on the track map coloured by speed,
    the other driver's line beside it, where the car left the road; below, speed, time
    gained or lost, steering, throttle, brake and position across the road against
    distance, for both drivers. With --animate, the lap as a video (MP4 or GIF).

    The agent (--run or --agent) and the other driver (--vs) drive the same car: the
    agent's. Agents drive deterministically and keep going after leaving the road.
    """
    from torcs_lab.torcs.errors import TorcsError
    from torcs_lab.training.agent_file import AgentFileError
    from torcs_lab.training.checkpoints import CheckpointError

    if sum(x is not None for x in (run, agent, experiment)) != 1:
        raise fail("give exactly one of --run RUN, --agent FILE and --experiment NAME")
    if out is not None and out.suffix.lower() not in FIGURE_SUFFIXES:
        raise fail(f"-o {out}: the figure is written as {', '.join(FIGURE_SUFFIXES)}")
    if animate is not None and animate.suffix.lower() not in ANIMATION_SUFFIXES:
        raise fail(f"--animate {animate}: the animation is written as "
                   f"{' or '.join(ANIMATION_SUFFIXES)}")
    if agent is not None and not agent.is_file():
        raise fail(f"--agent {agent}: no such file")
    track = check_track(track)
    engine = open_db(db)
    if experiment is not None:
        run = _newest_run(engine, experiment)
    try:
        me = _driver_source(engine, run, agent, track, lap_no, checkpoint, fresh, device)
        other = None
        if vs is not None:
            other = _other_source(engine, vs, track, lap_no, me.car, checkpoint, fresh, device)
    except (TorcsError, AgentFileError, CheckpointError, LookupError) as e:
        raise fail(str(e)) from None
    _draw(me, other, track, lap_no, out, animate, speedup)


def _newest_run(engine: Any, experiment: str) -> str:
    from torcs_lab import db as dbapi

    runs = dbapi.list_runs(engine, experiment=experiment)
    done = [r for r in runs if r.status == "done"]
    if not (done or runs):
        raise fail(f"--experiment {experiment}: no runs in the database (torcs-lab run "
                   f"{experiment})")
    return (done or runs)[-1].name


def _driver_source(engine: Any, run: str | None, agent: Path | None, track: str, lap_no: int,
                   checkpoint: str, fresh: bool, device: str) -> Any:
    from torcs_lab.training.laps import agent_file_lap

    with console.status(f"driving {agent or run} on {track}"):
        if agent is not None:
            return agent_file_lap(agent, track, lap_no)
        return _run_source(engine, run or "", track, lap_no, checkpoint, fresh, device)


def _run_source(engine: Any, run: str, track: str, lap_no: int, checkpoint: str, fresh: bool,
                device: str) -> Any:
    from torcs_lab import db as dbapi
    from torcs_lab.experiments.folders import run_uid
    from torcs_lab.training.laps import run_lap

    info = dbapi.get_run(engine, run)  # RunNotFoundError (a LookupError) names it
    return run_lap(engine, info.name, track, lap_no, checkpoint=checkpoint, fresh=fresh,
                   device=device, run_uid=run_uid(engine, info.id))


def _other_source(engine: Any, vs: str, track: str, lap_no: int, car: str, checkpoint: str,
                  fresh: bool, device: str) -> Any:
    from torcs_lab import db as dbapi
    from torcs_lab.training.baseline import BaselineError, builtin_robots
    from torcs_lab.training.laps import robot_lap

    robots = builtin_robots()
    if vs in robots:
        with console.status(f"{vs} on {track}"):
            try:
                return robot_lap(engine, vs, track, lap_no, car)
            except (BaselineError, ValueError) as e:
                raise fail(f"--vs {vs}: {e}") from None
    try:
        dbapi.parse_run_ref(vs)
    except ValueError:
        raise fail(f"--vs {vs!r}: neither a built-in robot ({', '.join(robots)}) nor a run "
                   "name (run12)") from None
    with console.status(f"{vs} on {track}"):
        return _run_source(engine, vs, track, lap_no, checkpoint, fresh, device)


def _draw(me: Any, other: Any, track: str, lap_no: int, out: Path | None,
          animate: Path | None, speedup: float) -> None:
    import numpy as np

    from torcs_lab.paths import results_dir
    from torcs_lab.plots.lap import driver_lap, lap_delta, write_lap_figure
    from torcs_lab.torcs.outline import track_outline

    outline = track_outline(track)
    length = float(outline["length"])
    laps = []
    for src in (me, other):
        if src is None:
            continue
        try:
            dl = driver_lap(src.telemetry, lap_no, length, src.label)
        except ValueError as e:
            raise fail(str(e)) from None
        if not np.isfinite(dl.samples[["x", "y"]].to_numpy()).all():
            raise fail(f"{src.label}: its telemetry has no positions (recorded from a server "
                       "without the pose extension); drive it again with --fresh")
        laps.append(dl)
        console.print(f"{src.label}: {src.source}")
    mine, theirs = laps[0], (laps[1] if len(laps) > 1 else None)
    if theirs is not None and theirs.label == mine.label:
        theirs.label = f"{theirs.label} (other)"
    console.print(f"lap {lap_no}: {mine.describe()}")
    if theirs is not None:
        console.print(f"        {theirs.describe()}")
        delta = lap_delta(mine, theirs)
        if len(delta):
            end = float(delta["delta_s"].iloc[-1])
            loss = delta["delta_s"].diff(50)  # over 100 m (2 m steps)
            worst = delta.loc[loss.idxmax()] if loss.notna().any() and loss.max() > 0 else None
            msg = (f"at {delta['d'].iloc[-1]:,.0f} m {mine.label} is {abs(end):.2f} s "
                   f"{'behind' if end > 0 else 'ahead'}")
            if worst is not None:
                msg += f" (losing most around {worst['d']:,.0f} m)"
            console.print(msg)
    name = f"lap-{_safe(mine.label)}-{track}" + (f"-vs-{_safe(theirs.label)}" if theirs else "")
    figure = out or results_dir() / "figures" / f"{name}.png"
    t0 = time.perf_counter()
    write_lap_figure(outline, mine, theirs, figure)
    console.print(f"figure: {figure} ({_size(figure)}, {time.perf_counter() - t0:.1f} s)")
    if animate is not None:
        from torcs_lab.plots.animation import animate_lap

        with console.status(f"rendering {animate.name}"):
            info = animate_lap(outline, mine, theirs, animate, speedup=speedup)
        console.print(f"animation: {animate} ({_size(animate)}, {info.frames} frames, "
                      f"{info.video_s:.1f} s at x{speedup:g}, rendered in {info.wall_s:.1f} s)")


def register(app: typer.Typer) -> None:
    app.command("lap")(lap)
