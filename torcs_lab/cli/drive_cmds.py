"""``torcs-lab drive`` and ``torcs-lab export-agent``: a trained driver, no database needed."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import typer

from torcs_lab.cli.options import (
    check_track,
    console,
    db_option,
    fail,
    fmt,
    metres,
    open_db,
    run_argument,
    split_list,
)
from torcs_lab.training.checkpoints import NAMED


def drive_cmd(
    agent: Path = typer.Option(..., "--agent", metavar="FILE",
                               help="An agent file (torcs-lab export-agent, or one committed "
                               "under results/), or a run checkpoint with --run."),
    track: str = typer.Option(..., "--track", metavar="TRACKS",
                              help="Track(s) to drive, comma-separated (any installed track: "
                              "torcs-lab tracks)."),
    laps: int = typer.Option(1, "--laps", min=1, help="Laps per track."),
    run: str = typer.Option(None, "--run", metavar="RUN",
                            help="The run a checkpoint FILE belongs to (says how it observes)."),
    builtin: bool = typer.Option(True, "--builtin/--no-builtin",
                                 help="Compare lap times with the best of berniw and inferno "
                                 "in the same car (raced once per track and cached)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per track."),
    db: str = db_option(),
) -> None:
    """Drive a saved agent's deterministic policy on any installed track.

    Each drive lasts the given laps or ends when the car leaves the road (|trackPos| > 1),
    turns around, stalls or runs past the race engine's lap-time limit. Prints the laps
    completed without leaving the road, their times, the distance before first leaving the
    road and the ratio of the best lap to the best built-in robot's lap in the same car.
    `--json` keys: track, laps, lap_times_s, distance_m, builtin_ratio (null when unknown),
    builtin_best_lap_s, builtin_driver, end, agent.
    """
    from torcs_lab.training.agent_file import AgentFileError, drive_agent, load_driver
    from torcs_lab.training.yardstick import best_builtin_lap

    tracks = [check_track(t) for t in split_list(track, "--track")]
    config = None
    if run is not None:
        from torcs_lab.db import RunNotFoundError, get_run

        try:
            config = get_run(open_db(db, write=False), run).config
        except RunNotFoundError as e:
            raise fail(str(e)) from e
    try:
        driver = load_driver(agent, config)
    except AgentFileError as e:
        raise fail(str(e)) from e
    for name in tracks:
        yard = best_builtin_lap(name, driver.meta.car) if builtin else None
        rep = drive_agent(driver, name, laps, builtin=yard)
        if as_json:
            print(json.dumps(asdict(rep)))
            continue
        times = ", ".join(f"{t:.2f}" for t in rep.lap_times_s) or "-"
        ratio = "-" if rep.builtin_ratio is None else \
            f"{rep.builtin_ratio:.2f}x {rep.builtin_driver} ({rep.builtin_best_lap_s:.2f} s)"
        console.print(f"{name}: {rep.laps}/{laps} lap(s) without leaving the road, lap times "
                      f"{times} s, {metres(rep.distance_m)} m before leaving the road, "
                      f"best lap vs built-in {ratio}; ended: {rep.end}", highlight=False)


def export_agent_cmd(
    run: str = run_argument("The run whose agent to export, as `torcs-lab runs` names it."),
    out: Path = typer.Option(..., "--out", "-o", metavar="FILE", help="The agent file to write."),
    checkpoint: str = typer.Option("best", "--checkpoint", metavar="NAME|FILE",
                                   help=f"{', '.join(NAMED)} (the agent at the periodic "
                                   "evaluation that drove the training tracks best), or the "
                                   "path of a checkpoint file."),
    db: str = db_option(),
) -> None:
    """Write a run's driver as a small agent file: the actor and how it observes (sensors,
    control rate, car), without critic, optimisers or replay buffer; `torcs-lab drive
    --agent FILE` drives it anywhere."""
    from torcs_lab.db import RunNotFoundError, get_run
    from torcs_lab.training.agent_file import export_agent
    from torcs_lab.training.checkpoints import CheckpointError, load_state, resolve_checkpoint

    engine = open_db(db, write=False)
    try:
        info = get_run(engine, run)
        path = resolve_checkpoint(info.checkpoint_dir, checkpoint)
    except (RunNotFoundError, CheckpointError, FileNotFoundError, ValueError) as e:
        raise fail(str(e)) from e
    try:  # the step the checkpoint was written at (eval-best and best lie before the end)
        steps = load_state(path.parent, path.stem).global_step
    except CheckpointError:  # a checkpoint file given by path may come without its state
        steps = info.steps_done
    source = (f"{info.name} ({info.experiment}/{info.variant}, seed {info.seed}), "
              f"{path.name}, {fmt(steps, ',.0f')} steps, config {info.config_hash}")
    written = export_agent(path, info.config, out, source)
    console.print(f"wrote {written} ({written.stat().st_size / 1e6:.2f} MB): {source}")


def register(app: typer.Typer) -> None:
    app.command("drive")(drive_cmd)
    app.command("export-agent")(export_agent_cmd)
