"""Where the results database and its migrations are, without importing SQLAlchemy.

The URL a command opens (``--db``, then ``$TORCS_LAB_DB``, then
``results/torcs-lab.db``) and the migrations' head revision, read off the files: both
are needed by commands that answer at once (``runs``, ``show``; see
``torcs_lab.db.direct``) as well as by ``torcs_lab.db.engine``.
"""

from __future__ import annotations

import os
import re
import sqlite3
from functools import lru_cache
from pathlib import Path

from torcs_lab.paths import REPO_ROOT, results_dir

ENV_DB = "TORCS_LAB_DB"
BUSY_TIMEOUT_MS = 60_000


def default_db_url() -> str:
    return f"sqlite:///{results_dir() / 'torcs-lab.db'}"


def normalize_db_url(url: str) -> str:
    """``postgres://`` and ``postgresql://`` mean psycopg 3 (the driver torcs-lab ships in
    its ``postgres`` extra); every other URL is returned as given."""
    for prefix in ("postgres://", "postgresql://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix):]
    return url


def resolve_db_url(url: str | None = None) -> str:
    """``url`` if given, else ``$TORCS_LAB_DB``, else SQLite at ``results/torcs-lab.db``."""
    return normalize_db_url(url or os.environ.get(ENV_DB) or default_db_url())


def migrations_dir() -> Path:
    """The Alembic script folder: ``migrations/`` of the checkout, or the installed package
    ``torcs_lab.migrations`` (see pyproject's package-dir mapping)."""
    repo = REPO_ROOT / "migrations"
    if (repo / "env.py").is_file():
        return repo
    try:
        from importlib.resources import files

        installed = Path(str(files("torcs_lab.migrations")))
        if (installed / "env.py").is_file():
            return installed
    except ModuleNotFoundError:
        pass
    raise FileNotFoundError(
        f"Alembic migrations not found (looked in {repo} and the torcs_lab.migrations package)"
    )


_REVISION = re.compile(r'^revision\s*=\s*"([^"]+)"', re.MULTILINE)
_DOWN_REVISION = re.compile(r'^down_revision\s*=\s*(None|"[^"]*")', re.MULTILINE)


@lru_cache(maxsize=1)
def heads_from_files() -> tuple[str, ...] | None:
    """The head revision(s), read off the migration files' ``revision``/``down_revision``
    lines without importing Alembic (200 ms of every command's start-up); None when a file
    does not declare them that plainly (then Alembic is asked)."""
    revisions, downs = set(), set()
    for path in (migrations_dir() / "versions").glob("[!_]*.py"):
        source = path.read_text()
        rev, down = _REVISION.search(source), _DOWN_REVISION.search(source)
        if rev is None or down is None:
            return None
        revisions.add(rev.group(1))
        if down.group(1) != "None":
            downs.add(down.group(1).strip('"'))
    return tuple(sorted(revisions - downs)) or None


def connect_sqlite_readonly(path: Path) -> sqlite3.Connection:
    """The SQLite file ``path`` opened read-only (``mode=ro``; where its folder is
    read-only too, ``immutable=1``: nobody can be writing it then), with the busy timeout."""
    mode = "mode=ro" if os.access(Path(path).parent, os.W_OK) else "immutable=1"
    uri = f"{Path(path).resolve().as_uri()}?{mode}"
    return sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_MS / 1000,
                           check_same_thread=False)
