"""Database fixtures for every test folder: SQLite files and a real PostgreSQL server.

- ``pg_server`` (session): a throw-away PostgreSQL cluster of Debian's server binaries
  (``make setup`` installs the ``postgresql`` package) in a temporary folder, listening
  on 127.0.0.1 and a free port only, with password (SCRAM) authentication over TCP. As
  root it runs as the ``postgres`` user (the server refuses to run as root). The tests
  that need it are skipped, saying why, only when no server binaries or no ``psycopg``
  are installed; under CI (``$CI`` set) that is a failure instead, so that a missing
  install step cannot hide behind a skip.
- ``pg_url``: a fresh, empty database on that server (dropped afterwards).
- ``db_url``: parametrized ``sqlite`` / ``postgresql``: the URL of a fresh, empty
  results database of each kind. Tests whose assertions only hold for SQLite take
  ``sqlite_url`` instead and are marked ``sqlite_only``.

The PostgreSQL URLs carry a random password (``PG_PASSWORD``), so tests can check that
no output ever shows it.

A suite started in the background (``nohup``, CI) inherits SIGINT ignored, and so would
every process a test starts: ``pytest_configure`` puts Python's own SIGINT handler back,
which a child receives as the default disposition, so the Ctrl-C tests test Ctrl-C.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

PG_PASSWORD = "pw-" + secrets.token_hex(8)


def pytest_configure(config: pytest.Config) -> None:
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
PG_USER = "postgres"


@dataclass(frozen=True)
class PgServer:
    host: str
    port: int
    user: str
    password: str
    data_dir: Path

    def url(self, database: str, *, password: str | None = None, port: int | None = None,
            scheme: str = "postgresql") -> str:
        pw = self.password if password is None else password
        return f"{scheme}://{self.user}:{pw}@{self.host}:{port or self.port}/{database}"

    def drop(self, database: str) -> None:
        """Drop ``database`` (and cut its connections) if it exists."""
        _drop_database(self, database)

    def admin(self):  # type: ignore[no-untyped-def]
        import psycopg

        return psycopg.connect(host=self.host, port=self.port, user=self.user,
                               password=self.password, dbname="postgres", autocommit=True)


def pg_bin_dir() -> Path | None:
    """The folder with Debian's ``initdb``/``pg_ctl``/``postgres`` (newest version)."""
    candidates = sorted(Path("/usr/lib/postgresql").glob("*/bin"),
                        key=lambda p: int(p.parent.name) if p.parent.name.isdigit() else 0,
                        reverse=True)
    which = shutil.which("pg_ctl")
    if which:
        candidates.append(Path(which).parent)
    for d in candidates:
        if all((d / b).is_file() for b in ("initdb", "pg_ctl", "postgres")):
            return d
    return None


def _unavailable(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"PostgreSQL tests cannot run in CI: {reason}", pytrace=False)
    pytest.skip(reason)


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    bindir = pg_bin_dir()
    if bindir is None:
        _unavailable("no PostgreSQL server binaries (initdb, pg_ctl): make setup installs "
                     "Debian's postgresql package")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        _unavailable("the psycopg driver is not installed: pip install -e '.[dev,postgres]' "
                     "(make setup does)")
    assert bindir is not None
    as_user: list[str] = []
    owner = None
    if os.geteuid() == 0:  # the server refuses to run as root
        try:
            owner = pwd.getpwnam(PG_USER)
        except KeyError:
            owner = pwd.getpwnam("nobody")
        as_user = ["runuser", "-u", owner.pw_name, "--"]
    root = Path(tempfile.mkdtemp(prefix="torcs-lab-pg-"))
    data = root / "data"
    pwfile = root / "pw"
    pwfile.write_text(PG_PASSWORD + "\n")
    if owner is not None:
        os.chown(root, owner.pw_uid, owner.pw_gid)
        os.chown(pwfile, owner.pw_uid, owner.pw_gid)
    os.chmod(root, 0o700)
    log = root / "server.log"
    env = {**os.environ, "LC_ALL": "C", "LANG": "C"}
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-U", PG_USER,
                    "--auth-local=trust", "--auth-host=scram-sha-256",
                    f"--pwfile={pwfile}", "-E", "UTF8", "--no-locale", "--no-sync"],
                   check=True, capture_output=True, env=env, cwd=root)
    port = 0
    for _ in range(5):  # a port taken between choosing and binding: another one
        port = free_tcp_port()
        opts = (f"-c listen_addresses=127.0.0.1 -p {port} -k {root} -c fsync=off "
                "-c synchronous_commit=off -c full_page_writes=off -c max_connections=60")
        res = subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-l",
                              str(log), "-w", "-t", "60", "-o", opts, "start"],
                             capture_output=True, text=True, env=env, cwd=root)
        if res.returncode == 0:
            break
    else:
        text = log.read_text() if log.exists() else res.stderr
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"the test PostgreSQL server did not start:\n{text[-2000:]}")
    server = PgServer("127.0.0.1", port, PG_USER, PG_PASSWORD, data)
    try:
        yield server
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate",
                        "-w", "stop"], capture_output=True, env=env, cwd=root)
        shutil.rmtree(root, ignore_errors=True)


def _create_database(server: PgServer) -> str:
    name = f"t_{secrets.token_hex(6)}"
    with server.admin() as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return name


def _drop_database(server: PgServer, name: str) -> None:
    for _ in range(3):
        with contextlib.suppress(Exception), server.admin() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
            return
        time.sleep(0.2)


@pytest.fixture
def pg_url(pg_server: PgServer) -> Iterator[str]:
    """A fresh, empty database on the test server (URL with its password)."""
    name = _create_database(pg_server)
    try:
        yield pg_server.url(name)
    finally:
        _drop_database(pg_server, name)


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A fresh, empty results database: SQLite file, then a PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}"
    return request.getfixturevalue("pg_url")

