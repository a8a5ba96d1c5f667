"""The ``torcs-lab`` command line.

One module per job, each registering its commands: ``torcs_cmds`` (simulator),
``run_cmds`` (queueing and training runs), ``tune_cmds`` (Ray Tune sweeps),
``results_cmds`` (reading results: runs, show, compare, report, export), ``db_cmds``
(migrations), ``training_cmds`` (evaluation, built-in baselines), ``lap_cmds`` (a lap on
the track map, against another driver), ``bench_cmds`` (benchmarks). What they share
(options, choice types, error
exits, opening the database) is in ``options``.

Start-up stays light: the command modules import torch, pandas, SQLAlchemy or plotnine only
inside the commands that use them (a test checks ``--help``, ``runs``, ``show``, ...).
"""

from __future__ import annotations

from torcs_lab.cli.options import new_app

app = new_app(
    "DDPG experiments on the real TORCS simulator: queue runs from experiments.toml, "
    "train headless at thousands of steps per second, keep every episode in SQLite, "
    "and draw the paper's figures."
)


def _register() -> None:
    from torcs_lab.cli import (
        bench_cmds,
        db_cmds,
        drive_cmds,
        lap_cmds,
        results_cmds,
        run_cmds,
        torcs_cmds,
        training_cmds,
        tune_cmds,
    )

    torcs_cmds.register(app)
    run_cmds.register(app)
    tune_cmds.register(app)
    results_cmds.register(app)
    training_cmds.register(app)
    drive_cmds.register(app)
    lap_cmds.register(app)
    db_cmds.register(app)
    bench_cmds.register(app)


_register()


def _one_line(exc: BaseException) -> str | None:
    """The one-line message of an error that says everything itself (database and
    checkpoint problems met mid-command); None for anything else (a bug: traceback)."""
    import sys

    from torcs_lab.db.errors import DatabaseError, explain
    from torcs_lab.training.checkpoints import CheckpointError

    if isinstance(exc, DatabaseError | CheckpointError):
        return str(exc)
    from sqlalchemy.exc import DBAPIError

    if isinstance(exc, DBAPIError):
        argv = sys.argv[1:]
        db = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--db"), None)
        db = db or next((a.split("=", 1)[1] for a in argv if a.startswith("--db=")), None)
        from torcs_lab.db.engine import resolve_db_url

        return str(explain(exc, resolve_db_url(db)))
    return None


def main() -> None:
    try:
        app()
    except Exception as e:  # noqa: BLE001 - known errors are one line, the rest a traceback
        line = _one_line(e)
        if line is None:
            raise
        from rich.markup import escape

        from torcs_lab.cli.options import err

        err.print(f"[red]error:[/red] {escape(line)}", highlight=False, soft_wrap=True)
        raise SystemExit(2) from None
