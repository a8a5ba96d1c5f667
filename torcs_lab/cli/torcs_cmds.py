"""``torcs-lab tracks``, ``torcs-lab torcs serve``, ``torcs-lab doctor``."""

from __future__ import annotations

import math
import signal
import threading
import time
from typing import Literal

import typer

from torcs_lab.cli.options import check_control_hz, check_track, console, err, fail, new_app

TrackCategory = Literal["road", "oval", "dirt"]  # TORCS's track folders

torcs_app = new_app("The TORCS simulator: run it as an SCR server.")


def tracks_cmd(
    category: TrackCategory | None = typer.Option(None, "--category", help="Only this category."),
) -> None:
    """List the tracks installed with TORCS: name, category, length and width."""
    from rich.table import Table

    from torcs_lab.torcs import tracks

    found = tracks.installed_tracks()
    if category is not None:
        found = [t for t in found if t.category == category]
    if not found:
        where = f"{tracks.data_dir()}/tracks" + (f"/{category}" if category else "")
        raise fail(f"no tracks under {where}; run `make setup`", 1)
    table = Table(title=f"TORCS tracks ({tracks.data_dir()})")
    table.add_column("name")
    table.add_column("category")
    table.add_column("length (m)", justify="right")
    table.add_column("width (m)", justify="right")
    for t in found:
        table.add_row(
            t.name,
            t.category,
            "?" if math.isnan(t.length_m) else f"{t.length_m:,.0f}",
            "?" if math.isnan(t.width_m) else f"{t.width_m:g}",
        )
    console.print(table)


def serve_cmd(
    track: str = typer.Option(
        "g-track-1", "--track", metavar="TRACK", help="Track name (see `torcs-lab tracks`)."
    ),
    port: int = typer.Option(
        3001, "--port", min=1, max=65535, help="UDP port on 127.0.0.1 to listen on."
    ),
    control_hz: float = typer.Option(
        50.0, "--control-hz", help="Control rate; must divide 50 (50, 25, 10, 5, ...)."
    ),
    car: str = typer.Option("car1-trb1", "--car", metavar="CAR", help="TORCS car."),
    timeout: float = typer.Option(
        0.0,
        "--timeout",
        min=0.0,
        help="Seconds the robot waits for each action before it ends the race "
        "(sends ***timeout***); 0 waits forever.",
    ),
    laps: int = typer.Option(1000, "--laps", min=1, help="Race length in laps."),
    races: int = typer.Option(
        0, "--races", min=0, help="Stop after this many races; 0 serves until Ctrl-C."
    ),
) -> None:
    """Run TORCS headless with the lockstep SCR robot, waiting for any SCR client.

    Each race waits for a client's SCR(init ...) handshake, then simulates one
    control step per action received. When a race ends (race end, or the client
    sends meta=1) a new one starts on the same port.
    """
    from torcs_lab.torcs import launcher
    from torcs_lab.torcs.errors import TorcsNotInstalled

    check_track(track)
    repeat = check_control_hz(control_hz)
    spec = launcher.RaceSpec(
        track=track,
        car=car,
        port=port,
        repeat=repeat,
        timeout_ms=int(timeout * 1000),
        connect_ms=0,
        laps=laps,
    )
    try:
        proc = launcher.TorcsProcess()
    except TorcsNotInstalled as e:
        raise fail(str(e), 1) from None
    stop = {"now": False}

    def _on_signal(signum: int, frame: object) -> None:
        stop["now"] = True

    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _on_signal) if main_thread else None
    served = 0
    try:
        while not stop["now"] and (races == 0 or served < races):
            try:
                proc.start(spec)
            except ValueError as e:
                raise fail(str(e)) from None
            console.print(
                f"SCR server listening on 127.0.0.1:{port} (track {track}, car {car}, "
                f"{control_hz:g} Hz = {spec.repeat} tick(s) per action); waiting for "
                "an SCR client",
                highlight=False,
            )
            while proc.alive() and not stop["now"]:
                time.sleep(0.05)
            rc = proc.returncode()
            served += 1
            if stop["now"]:
                break
            if rc not in (0, None):
                tail = proc.log_tail()
                if "cannot bind" in tail:
                    raise fail(f"port {port} is in use: {tail.splitlines()[-1]}", 1)
                console.print(
                    f"race ended (torcs-bin exit status {rc}): "
                    f"{tail.splitlines()[-1] if tail else ''}",
                    highlight=False,
                )
            else:
                console.print("race ended", highlight=False)
    except KeyboardInterrupt:
        pass
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)
        proc.close()


def doctor_cmd(
    no_smoke: bool = typer.Option(
        False, "--no-smoke", help="Skip the short real TorcsEnv episode."
    ),
) -> None:
    """Check TORCS, its headers, the robot build and ABI, the overlay, the Python deps and
    the native DDPG update.

    Prints the fix for each missing piece; exits 1 when a required one is missing.
    """
    from rich.table import Table

    from torcs_lab.agent import native
    from torcs_lab.torcs.doctor import Check, run_checks

    checks = run_checks(smoke=not no_smoke)
    ok, detail = native.status()  # optional: without it the agent runs its Python update
    checks.append(Check("native DDPG update", ok, detail, "" if ok else "make native",
                        required=False))
    table = Table(title="torcs-lab doctor")
    table.add_column("check")
    table.add_column("status")
    table.add_column("detail", overflow="fold")
    table.add_column("fix")
    for c in checks:
        status = (
            "[green]ok[/green]"
            if c.ok
            else ("[red]MISSING[/red]" if c.required else "[yellow]warn[/yellow]")
        )
        table.add_row(c.name, status, c.detail, c.fix)
    console.print(table)
    bad = [c for c in checks if c.required and not c.ok]
    if bad:
        fixes = sorted({c.fix for c in bad if c.fix})
        err.print(f"[red]{len(bad)} problem(s).[/red] Fix: {' ; '.join(fixes)}", highlight=False)
        raise typer.Exit(1)
    console.print("[green]all good[/green]")


def register(app: typer.Typer) -> None:
    app.command("tracks")(tracks_cmd)
    app.command("doctor")(doctor_cmd)
    torcs_app.command("serve")(serve_cmd)
    app.add_typer(torcs_app, name="torcs")
