"""Opening the results database: URL resolution and checks, SQLite pragmas, migrations.

``open_engine()`` is the one way in. It resolves the URL (argument, then
``$TORCS_LAB_DB``, then ``sqlite:///results/torcs-lab.db``), checks it before anything
is touched, makes SQLite safe for several writer processes (WAL, a busy timeout,
``BEGIN IMMEDIATE`` for every transaction so that read-then-write never deadlocks into
``database is locked``), and upgrades the schema to the Alembic head (a cheap version
check when current).

``create=False`` (commands that only read): a database that is not there is an error
(``NoDatabaseError``), never a new empty file or folder; a SQLite file this process may
not write is opened read-only. ``create=True`` (commands that write): a missing SQLite
file (and its folder) or PostgreSQL database is created, and ``announce`` is told so.
Every failure is a one-line ``torcs_lab.db.errors.DatabaseError`` naming the database
(password masked) and what to do.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session

from torcs_lab.db.errors import (
    DatabaseError,
    DatabaseUrlError,
    NoDatabaseError,
    explain,
    mask_url,
    sqlite_readonly_message,
)
from torcs_lab.db.location import (
    BUSY_TIMEOUT_MS,
    connect_sqlite_readonly,
    heads_from_files,
    migrations_dir,
    resolve_db_url,
)

PG_CONNECT_TIMEOUT_S = 10
SUPPORTED_BACKENDS = ("sqlite", "postgresql")
# Any 64-bit number works; it only has to be the same for every torcs-lab process.
_PG_MIGRATION_LOCK = 7_311_842_001

Announce = Callable[[str], None]


def check_db_url(url: str | None = None) -> URL:
    """The parsed URL, or a ``DatabaseUrlError`` saying what a URL must look like. Does not
    connect (the check every command makes before it queues or writes anything)."""
    raw = resolve_db_url(url)
    try:
        u = make_url(raw)
    except Exception as e:  # noqa: BLE001 - ArgumentError and friends
        raise explain(e, raw) from None
    if u.get_backend_name() not in SUPPORTED_BACKENDS:
        raise DatabaseUrlError(
            f"cannot open the results database {mask_url(u)!r}: unknown URL scheme "
            f"{u.drivername!r}; use sqlite:///PATH (a file) or "
            "postgresql://USER@HOST[:PORT]/DBNAME (a server)")
    if u.get_backend_name() == "postgresql" and not u.database:
        raise DatabaseUrlError(
            f"{mask_url(u)} names no database: postgresql://USER@HOST[:PORT]/DBNAME")
    return u


def sqlite_path(url: str | URL) -> Path | None:
    """The database file of a SQLite URL (None for other dialects and in-memory SQLite)."""
    u = url if isinstance(url, URL) else make_url(url)
    if u.get_backend_name() != "sqlite" or not u.database or u.database == ":memory:":
        return None
    db = u.database
    if db.startswith("file:"):
        db = db[len("file:"):].split("?", 1)[0]
    return Path(db)


def _sqlite_hooks(engine: Engine, *, readonly: bool) -> None:
    # pysqlite's own transaction handling defers BEGIN and commits around DDL; turn it
    # off and emit BEGIN IMMEDIATE ourselves (SQLAlchemy docs: "Serializable isolation /
    # Savepoints / Transactional DDL"). IMMEDIATE takes the write lock up front, so two
    # workers claiming a run queue behind each other instead of failing on upgrade.
    # A read-only engine only reads: plain autocommit SELECTs, no journal-mode change.
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        if not readonly:
            cur.execute("PRAGMA journal_mode = WAL")
            cur.execute("PRAGMA synchronous = NORMAL")
        cur.execute("PRAGMA foreign_keys = ON")
        cur.close()

    if not readonly:
        @event.listens_for(engine, "begin")
        def _on_begin(conn) -> None:  # type: ignore[no-untyped-def]
            conn.exec_driver_sql("BEGIN IMMEDIATE")


def make_engine(url: str | None = None, *, readonly: bool = False) -> Engine:
    """An engine for ``url`` (resolved as in ``resolve_db_url``): no checks, no migration,
    nothing created. ``readonly`` (SQLite): open the file read-only (``mode=ro``; where
    its folder is read-only too, ``immutable=1``: nobody can be writing it then)."""
    url = resolve_db_url(url)
    path = sqlite_path(url)
    kwargs: dict[str, object] = {}
    if path is not None:
        kwargs["connect_args"] = {"timeout": BUSY_TIMEOUT_MS / 1000}
        if readonly:
            kwargs = {"creator": lambda: connect_sqlite_readonly(path)}
    elif make_url(url).get_backend_name() == "postgresql":
        kwargs["connect_args"] = {"connect_timeout": PG_CONNECT_TIMEOUT_S}
    try:
        engine = create_engine(url, **kwargs)
    except Exception as e:  # noqa: BLE001 - unknown scheme, missing driver: one line
        raise explain(e, url) from None
    if engine.dialect.name == "sqlite":
        _sqlite_hooks(engine, readonly=readonly)
    return engine


def alembic_config(url: str | None = None):  # type: ignore[no-untyped-def]
    """An Alembic ``Config`` pointing at our migrations (no alembic.ini needed)."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.set_main_option("sqlalchemy.url", resolve_db_url(url).replace("%", "%%"))
    return cfg


@lru_cache(maxsize=1)
def head_revisions() -> tuple[str, ...]:
    """The migrations' head revision(s): read off the files when they declare them plainly
    (no Alembic import), else from Alembic's script directory."""
    heads = heads_from_files()
    if heads is not None:
        return heads
    from alembic.script import ScriptDirectory

    return tuple(sorted(ScriptDirectory.from_config(alembic_config()).get_heads()))


def _stored_revisions(engine: Engine) -> tuple[str, ...] | None:
    """The revisions in the database's ``alembic_version`` table, by plain SQL; None when
    there is no such table (a new or foreign database)."""
    from sqlalchemy.exc import OperationalError, ProgrammingError

    try:
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT version_num FROM alembic_version")).scalars()
            return tuple(sorted(rows))
    except (OperationalError, ProgrammingError) as e:
        # only "there is no such table": a server that is down, a wrong password, a
        # read-only or locked file are errors that open_engine words in one line
        msg = str(getattr(e, "orig", None) or e).lower()
        if "alembic_version" in msg and ("no such table" in msg or "does not exist" in msg):
            return None
        raise


def current_revisions(engine: Engine) -> tuple[str, ...]:
    """The database's Alembic revisions (``()`` for a new database), read by plain SQL:
    importing Alembic costs every command ~200 ms of start-up."""
    return _stored_revisions(engine) or ()


def upgrade(engine: Engine, revision: str = "head") -> bool:
    """Migrate the database of ``engine`` to ``revision``; True when something ran.

    Safe with several processes starting at once: on SQLite the migration runs inside
    one BEGIN IMMEDIATE transaction (Alembic re-reads the version inside it), on
    PostgreSQL under a transaction-scoped advisory lock.
    """
    if revision == "head":
        stored = _stored_revisions(engine)
        if stored is not None and stored == head_revisions():
            return False
    from alembic import command

    cfg = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)
    return True


def downgrade(engine: Engine, revision: str) -> None:
    """Migrate the database of ``engine`` down to ``revision`` (for tests and by hand)."""
    from alembic import command

    cfg = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)


# --------------------------------------------------------------------------- checks


def _check_sqlite(url: str, path: Path, *, create: bool) -> tuple[bool, bool]:
    """Before connecting to a SQLite file: (readonly, will_create). Raises the one-line
    error for a missing file (``create=False``), a folder, a file that is no SQLite
    database, and a read-only file or folder (``create=True``, i.e. a writing command)."""
    where = mask_url(url)
    if path.is_dir():
        raise DatabaseError(f"{where} names a folder ({path}), not a database file")
    if not path.exists():
        if not create:
            hint = "" if path.parent.is_dir() else f" (the folder {path.parent} does not exist)"
            raise NoDatabaseError(
                f"no results database at {where}{hint}; nothing was created. Check --db, "
                "or create one with a command that writes (torcs-lab queue/run, or "
                "torcs-lab db upgrade)")
        parent = path.parent
        existing = next((p for p in (parent, *parent.parents) if p.exists()), None)
        if existing is not None and not os.access(existing, os.W_OK):
            raise DatabaseError(
                f"cannot create the results database {where}: the folder {existing} is "
                "read-only; choose a writable place with --db")
        return False, True
    # Never open() the file here to look at it: closing any descriptor of a SQLite file
    # drops every POSIX lock this process holds on it (SQLite's own connections included).
    # SQLite itself says "file is not a database"; ``explain`` words it.
    if not os.access(path, os.R_OK):
        raise DatabaseError(
            f"cannot read the results database {where}: permission denied on {path}")
    writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
    if not writable and create:
        raise DatabaseError(sqlite_readonly_message(url, path))
    return not writable, False


def _at_head_readonly(url: str) -> bool:
    """Whether the SQLite file at ``url``, opened read-only, is at the migrations' head."""
    probe = make_engine(url, readonly=True)
    try:
        return current_revisions(probe) == head_revisions()
    except Exception:  # noqa: BLE001 - not a database, locked...: the writable path says why
        return False
    finally:
        probe.dispose()


def _create_pg_database(u: URL) -> bool:
    """CREATE DATABASE for a URL whose database is missing on a reachable server; True when
    this call created it (False: another process did meanwhile)."""
    admin = create_engine(u.set(database="postgres"), isolation_level="AUTOCOMMIT",
                          connect_args={"connect_timeout": PG_CONNECT_TIMEOUT_S})
    try:
        with admin.connect() as conn:
            name = conn.dialect.identifier_preparer.quote(u.database or "")
            try:
                conn.exec_driver_sql(f"CREATE DATABASE {name}")
            except Exception as e:  # noqa: BLE001
                if "already exists" in str(e):
                    return False
                raise
        return True
    finally:
        admin.dispose()


def open_engine(
    url: str | None = None,
    *,
    migrate: bool = True,
    create: bool = True,
    announce: Announce | None = None,
) -> Engine:
    """Open the results database at ``url`` (see ``resolve_db_url``), migrated to head.

    ``create``: a command that writes may create the database (``announce`` gets one line
    saying so); with ``create=False`` a missing database is a ``NoDatabaseError`` and a
    SQLite file this process cannot write is opened read-only. Every problem is a
    one-line ``DatabaseError``.
    """
    raw = resolve_db_url(url)
    u = check_db_url(raw)
    where = mask_url(u)
    path = sqlite_path(u)
    readonly, created = False, False
    if path is not None:
        readonly, created = _check_sqlite(raw, path, create=create)
        if not create and not readonly and migrate and _at_head_readonly(raw):
            # a reading command on a migrated file opens it read-only: a writable
            # connection would switch the file to WAL, changing a committed database's
            # bytes (results/*/torcs-lab.db) by reading it
            readonly = True
        if created:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise DatabaseError(f"cannot create the folder of {where}: {e}") from None
    engine = make_engine(raw, readonly=readonly)
    try:
        try:
            revs = current_revisions(engine)
        except Exception as e:  # noqa: BLE001
            err = explain(e, raw)
            if not (create and isinstance(err, NoDatabaseError)
                    and u.get_backend_name() == "postgresql"):
                raise err from None
            engine.dispose()
            made = _create_pg_database(u)
            engine = make_engine(raw)
            revs = current_revisions(engine)
            if made and announce is not None:
                announce(f"created database {u.database!r} on the PostgreSQL server at "
                         f"{u.host or 'localhost'}:{u.port or 5432}")
        if not revs and not create:
            raise NoDatabaseError(
                f"no results database at {where}: it holds no torcs-lab tables and nothing "
                "was created. Check --db, or create one with a command that writes "
                "(torcs-lab queue/run, or torcs-lab db upgrade)")
        if readonly:
            if migrate and revs != head_revisions():
                raise DatabaseError(
                    f"the results database {where} is read-only and at revision "
                    f"{','.join(revs) or 'none'}, but this torcs-lab needs "
                    f"{','.join(head_revisions())}: make it writable once (any command "
                    "migrates it), or open a writable copy")
        elif migrate:
            upgrade(engine)
            if announce is not None and (created or not revs):
                what = f"{path}" if path is not None else where
                announce(f"created a new results database at {what}")
    except DatabaseError:
        engine.dispose()
        raise
    except Exception as e:  # noqa: BLE001 - a driver's error: one line
        engine.dispose()
        raise explain(e, raw) from None
    return engine


@contextmanager
def session_scope(engine: Engine) -> Iterator[Session]:
    """A session that commits on success and rolls back on error."""
    with Session(engine, expire_on_commit=False) as session:
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
