"""What the commands share, in one place: the Typer app settings, the consoles, the
``--db``, ``--experiments``, ``--device`` and hidden ``--trainer`` options, the choice
types, error exits, opening the results database, run names and the experiments file.

Kept light: importing it (and so ``torcs-lab --help``) loads neither torch, pandas,
SQLAlchemy nor plotnine; the helpers import what they need when called.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import typer

from torcs_lab.cli.console import make_console

if TYPE_CHECKING:
    from sqlalchemy import Engine

    from torcs_lab.experiments.loader import ExperimentsFile

console = make_console()
err = make_console(stderr=True)

# Choice types: Typer turns a Literal into a click.Choice, so --help lists the values and
# click rejects anything else before the command runs.
Device = Literal["cpu", "cuda", "auto"]  # torcs_lab.agent.ddpg.resolve_device
RunStatus = Literal["queued", "running", "done", "failed", "cancelled"]  # db.models.RUN_STATUSES

DB_HELP = (
    "Results database, any SQLAlchemy URL (PostgreSQL to share one between machines); "
    "default $TORCS_LAB_DB, else sqlite:///results/torcs-lab.db."
)


def new_app(help: str, **settings: Any) -> typer.Typer:
    """A Typer app (or command group) with the CLI's settings.

    ``rich_markup_mode=None``: Typer 0.29's rich help panel prints every option's type
    column, flags included (``--help <bool>``); click's plain help, which this selects,
    shows flags as plain flags and value options with their metavar or choices.
    """
    return typer.Typer(
        help=help,
        no_args_is_help=True,
        add_completion=False,
        rich_markup_mode=None,
        pretty_exceptions_show_locals=False,
        **settings,
    )


def db_option() -> Any:
    return typer.Option(None, "--db", metavar="URL", help=DB_HELP, show_default=False)


def experiments_option() -> Any:
    return typer.Option(
        Path("experiments.toml"), "--experiments", metavar="FILE", help="The experiments file."
    )


def trainer_option() -> Any:
    return typer.Option(
        None,
        "--trainer",
        hidden=True,
        envvar="TORCS_LAB_TRAINER",
        help="Trainer class as module:Class or file.py:Class (tests).",
    )


def device_option(default: Device | None = None, help: str | None = None) -> Any:
    """``--device`` (annotate the parameter ``Device`` or ``Device | None``)."""
    return typer.Option(
        default,
        "--device",
        help=help or "Torch device: cpu, cuda or auto (cuda when available).",
    )


def run_argument(help: str = "Run name as `torcs-lab runs` prints it, e.g. run12.") -> Any:
    return typer.Argument(..., metavar="RUN", help=help, show_default=False)


def fail(msg: str, code: int = 2) -> typer.Exit:
    """Print ``error: msg`` to stderr; returns the exit to raise (``raise fail(...)``).
    ``msg`` is plain text (``[postgres]`` in a message is not rich markup)."""
    from rich.markup import escape

    err.print(f"[red]error:[/red] {escape(msg)}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def warn(msg: str) -> None:
    err.print(f"[yellow]warning:[/yellow] {msg}", highlight=False, soft_wrap=True)


def open_db(db: str | None, *, write: bool = True) -> Engine:
    """The results database at ``--db`` (migrated to head); one line naming it and what to
    do if it cannot be opened. Commands that only read (``write=False``) never create a
    database: none at the URL is that one line. Commands that write create it and say so.
    """
    from torcs_lab.db import open_engine
    from torcs_lab.db.errors import DatabaseError, mask_text

    try:
        return open_engine(db, create=write,  # (the notice goes to stderr, with warnings)
                           announce=lambda msg: err.print(msg, highlight=False))
    except DatabaseError as e:
        raise fail(str(e)) from None
    except Exception as e:  # noqa: BLE001 - anything else: still one line, no password
        first = (str(e).splitlines() or [type(e).__name__])[0]
        raise fail(f"cannot open the results database {shown_db_url(db)}: "
                   f"{mask_text(first)}") from None


def open_reader(db: str | None) -> Any:
    """What ``runs`` and ``show`` read ``--db`` through (``torcs_lab.db.direct``): a SQLite
    file at the migrations' head by plain sqlite3 (no SQLAlchemy to import), anything else
    through the ORM on ``open_db(db, write=False)``."""
    from torcs_lab.db.direct import DirectReader, reads_of

    return DirectReader.open(db) or reads_of(open_db(db, write=False))


def db_url(db: str | None) -> str:
    """The URL to connect with (it may hold a password: never print it; see
    ``shown_db_url``)."""
    from torcs_lab.db import resolve_db_url

    return resolve_db_url(db)


def shown_db_url(db: str | None) -> str:
    """The URL as commands print it: its password masked."""
    from torcs_lab.db.errors import mask_url

    return mask_url(db_url(db))


def run_id(ref: str) -> int:
    """``run12`` (or ``12``) -> 12; a clear error for anything else."""
    from torcs_lab.db import parse_run_ref

    try:
        return parse_run_ref(ref)
    except ValueError as e:
        raise fail(str(e)) from e


def load_experiments_file(path: Path, check_tracks: bool = True) -> ExperimentsFile:
    """The experiments file, validated; every problem in it is printed."""
    from torcs_lab.experiments.loader import ConfigError, load_experiments

    try:
        return load_experiments(path, check_tracks=check_tracks)
    except ConfigError as e:
        raise fail(f"invalid experiments file:\n{e}") from e


def check_track(track: str, option: str = "--track") -> str:
    """The installed track ``track``; an error listing the tracks otherwise."""
    from torcs_lab.torcs.tracks import UnknownTrackError, find_track

    try:
        return find_track(track).name
    except UnknownTrackError as e:
        raise fail(f"{option}: {e}") from None


def check_control_hz(control_hz: float) -> int:
    """The action repeat for ``control_hz``, which must divide TORCS's 50 Hz."""
    k = 50.0 / control_hz if control_hz > 0 else math.inf
    if not math.isfinite(k) or abs(k - round(k)) > 1e-9 or control_hz > 50:
        raise fail(f"--control-hz {control_hz:g}: must divide 50 (50, 25, 10, 5, ...)")
    return int(round(k))


def split_list(value: str, option: str, example: str = "a,b") -> list[str]:
    """``"a, b,c"`` -> ``["a", "b", "c"]``; an empty list is an error naming ``option``."""
    items = [v.strip() for v in value.split(",") if v.strip()]
    if not items:
        raise fail(f"{option} {value!r}: give a comma-separated list, e.g. {example}")
    return items


def parse_seeds(seeds: str | None) -> list[int] | None:
    """``--seeds 0,1,2`` -> [0, 1, 2]; None stays None (the experiments file's seeds)."""
    if seeds is None:
        return None
    try:
        return [int(s) for s in split_list(seeds, "--seeds", "0,1,2")]
    except ValueError:
        raise fail(
            f"--seeds {seeds!r}: expected integers separated by commas, e.g. 0,1,2"
        ) from None


def fmt(v: float | None, spec: str = ",.1f") -> str:
    """A number for a table cell; ``-`` for None or NaN (pandas' missing value)."""
    return "-" if v is None or v != v else format(v, spec)


def metres(v: float, spec: str = ",.0f") -> str:
    """Whole metres for a table cell; never "-0" (a car that rolled back a few millimetres
    before it stopped)."""
    return format(v, spec) if round(v) != 0 else "0"


def when(t: object) -> str:
    return "-" if t is None else f"{t:%Y-%m-%d %H:%M:%S} UTC"
