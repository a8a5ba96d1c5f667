"""``torcs-lab db upgrade``: the results database's migrations."""

from __future__ import annotations

import typer

from torcs_lab.cli.options import console, db_option, err, fail, new_app, shown_db_url

db_app = new_app("The results database: migrations.")


@db_app.command("upgrade")
def db_upgrade_cmd(
    revision: str = typer.Option(
        "head", "--revision", metavar="REVISION", help="Target Alembic revision."
    ),
    db: str = db_option(),
) -> None:
    """Apply the Alembic migrations (every command also does this on start). Creates the
    database (a SQLite file, or a PostgreSQL database on a reachable server) when it is
    not there yet, and says so."""
    from torcs_lab.db import open_engine, upgrade
    from torcs_lab.db.engine import current_revisions
    from torcs_lab.db.errors import DatabaseError, explain

    try:
        engine = open_engine(db, migrate=False, create=True,
                             announce=lambda msg: err.print(msg, highlight=False))
        before = current_revisions(engine)
        ran = upgrade(engine, revision)
        after = current_revisions(engine)
    except DatabaseError as e:
        raise fail(str(e)) from None
    except Exception as e:  # noqa: BLE001 - a driver's error mid-migration: one line
        raise fail(str(explain(e, engine.url if "engine" in locals() else db))) from None
    console.print(
        f"{shown_db_url(db)}: {','.join(before) or 'empty'} -> "
        f"{','.join(after)}" + ("" if ran else " (already current)"),
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.add_typer(db_app, name="db")
