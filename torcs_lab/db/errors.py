"""Database problems said in one line: which database, what is wrong, what to do.

Every way into the results database (``torcs_lab.db.engine.open_engine``) turns the
driver's exceptions into a ``DatabaseError`` whose message is one sentence naming the
database (its URL with the password masked) and the way out; the CLI prints it as is.
``explain(exc, url)`` does the translation for errors raised later, mid-command.

No message, log line or error here ever shows a password: ``mask_url`` replaces it by
``***`` and ``mask_text`` does the same for any URL inside a driver's message.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from sqlalchemy.engine import URL, make_url

_URL_PASSWORD = re.compile(r"(?P<head>[a-zA-Z][\w+.-]*://[^:/@\s]*):(?P<pw>[^@\s]*)@")
_PG_PASSWORD_KV = re.compile(r"(password\s*=\s*)('[^']*'|\S+)", re.IGNORECASE)


class DatabaseError(RuntimeError):
    """The results database cannot be used; the message is one line for the user."""


class NoDatabaseError(DatabaseError):
    """A command that only reads found no results database at the URL (and made none)."""


class DatabaseUrlError(DatabaseError, ValueError):
    """The ``--db`` value is not a URL torcs-lab can use."""


def mask_url(url: str | URL | None) -> str:
    """``url`` with its password replaced by ``***`` (for every message and log line)."""
    if url is None:
        return ""
    if isinstance(url, URL):
        return url.render_as_string(hide_password=True)
    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not parseable: mask by pattern
        return mask_text(str(url))


def mask_text(text: str) -> str:
    """``text`` with the password of every ``scheme://user:password@`` URL and every
    ``password=...`` connection parameter masked."""
    text = _URL_PASSWORD.sub(lambda m: f"{m.group('head')}:***@", text)
    return _PG_PASSWORD_KV.sub(lambda m: f"{m.group(1)}***", text)


def _first_line(exc: BaseException) -> str:
    orig = getattr(exc, "orig", None) or exc
    lines = [ln.strip() for ln in str(orig).splitlines() if ln.strip()]
    return mask_text(lines[0]) if lines else type(orig).__name__


def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK)


def sqlite_readonly_message(url: str, path: Path) -> str:
    """Why SQLite cannot write at ``path`` (the file or its folder), and what to do."""
    where = mask_url(url)
    if path.exists() and not _writable(path):
        return (f"the results database {where} is read-only (file {path}): make it writable "
                f"(chmod u+w {path}) or give a writable copy with --db")
    folder = path.parent
    return (f"the results database {where} is in a read-only folder ({folder}): SQLite "
            f"writes its journal files beside the database, so make {folder} writable or "
            f"copy the database to a writable folder and pass it with --db")


def explain(exc: BaseException, url: str | URL | None) -> DatabaseError:
    """A ``DatabaseError`` (one line, URL masked) for a driver or SQLAlchemy exception
    raised while using the database at ``url``. Already-translated errors pass through."""
    if isinstance(exc, DatabaseError):
        return exc
    raw = url.render_as_string(hide_password=False) if isinstance(url, URL) else (url or "")
    where = mask_url(raw)
    msg = _first_line(exc)
    low = msg.lower()
    name = type(exc).__name__
    backend = ""
    try:
        backend = make_url(raw).get_backend_name() if raw else ""
    except Exception:  # noqa: BLE001
        backend = ""

    if name == "NoSuchModuleError" or "can't load plugin" in low:
        scheme = raw.split("://", 1)[0] if "://" in raw else raw
        return DatabaseUrlError(
            f"cannot open the results database {where!r}: unknown URL scheme {scheme!r}; "
            "use sqlite:///PATH (a file) or postgresql://USER@HOST[:PORT]/DBNAME (a server)")
    if isinstance(exc, ModuleNotFoundError | ImportError) or "no module named" in low:
        mod = getattr(exc, "name", None) or msg
        if "psycopg" in low or backend == "postgresql":
            return DatabaseError(
                f"{where} needs the PostgreSQL driver psycopg, which is not installed ({mod}): "
                "pip install 'torcs-lab[postgres]' (make setup installs it)")
        return DatabaseError(f"{where} needs a database driver that is not installed ({msg})")

    if backend == "sqlite":
        path = _sqlite_file(raw)
        if "readonly" in low or "read-only" in low:
            return DatabaseError(sqlite_readonly_message(raw, path) if path else
                                 f"the results database {where} is read-only")
        if "not a database" in low or "malformed" in low or "encrypted" in low:
            return DatabaseError(
                f"{path or where} is not a SQLite database (or it is damaged): check --db, "
                "or give a new file name to start a new database")
        if "unable to open" in low:
            if path is not None and not path.parent.is_dir():
                return NoDatabaseError(
                    f"no results database at {where}: the folder {path.parent} does not exist")
            if path is not None and path.is_dir():
                return DatabaseError(f"{where} names a folder ({path}), not a database file")
            if path is not None and not _writable(path.parent):
                return DatabaseError(sqlite_readonly_message(raw, path))
            return DatabaseError(f"cannot open the results database {where}: {msg}")
        if "locked" in low or "busy" in low:
            return DatabaseError(
                f"the results database {where} stayed locked by another process for the "
                "whole busy timeout: is a process stuck (stopped with Ctrl-Z, or on a "
                "network file system)? Try again once it is gone")
        if "disk i/o" in low or "disk is full" in low or "database or disk is full" in low:
            return DatabaseError(f"cannot write the results database {where}: {msg}")
        return DatabaseError(f"results database {where}: {msg}")

    if backend == "postgresql":
        u = make_url(raw)
        server = f"{u.host or 'localhost'}:{u.port or 5432}"
        if "password authentication failed" in low or "no password supplied" in low:
            return DatabaseError(
                f"the PostgreSQL server at {server} refused the login of user "
                f"{u.username or '(none)'!r} (wrong or missing password) for {where}: check "
                "the user and password in the URL or in ~/.pgpass")
        if re.search(r'role "[^"]*" does not exist', low):
            return DatabaseError(
                f"the PostgreSQL server at {server} has no user {u.username!r} ({where}): "
                "check the user name in the URL")
        if re.search(r'database "[^"]*" does not exist', low):
            return NoDatabaseError(
                f"no database {u.database!r} on the PostgreSQL server at {server} ({where}): "
                f"create it (createdb {u.database}) or let a writing command create it")
        if ("connection refused" in low or "could not connect" in low
                or "is the server running" in low or "connection timeout" in low
                or "timeout expired" in low or "no route to host" in low
                or "name or service not known" in low or "could not translate host" in low
                or "failed to resolve host" in low or "connection failed" in low):
            return DatabaseError(
                f"cannot reach the PostgreSQL server at {server} for {where} ({msg}): is it "
                "running and listening there? Check host and port in the URL")
        if "permission denied" in low or "must be owner" in low:
            return DatabaseError(
                f"user {u.username!r} may not do this in {where} ({msg}): grant the user the "
                "rights on the database, or use its owner")
        if "read-only transaction" in low:
            return DatabaseError(f"the PostgreSQL database {where} is read-only ({msg})")
        return DatabaseError(f"PostgreSQL database {where}: {msg}")

    if name == "ArgumentError" or "could not parse" in low:
        hint = f" (for the file {raw}: sqlite:///{raw})" if raw and "://" not in raw else ""
        return DatabaseUrlError(
            f"--db {where!r} is not a database URL{hint}: use sqlite:///PATH (a file) or "
            "postgresql://USER@HOST[:PORT]/DBNAME (a server)")
    return DatabaseError(f"results database {where}: {msg}")


def _sqlite_file(raw: str) -> Path | None:
    from torcs_lab.db.engine import sqlite_path  # the one parser of SQLite URLs

    try:
        return sqlite_path(raw)
    except Exception:  # noqa: BLE001
        return None
