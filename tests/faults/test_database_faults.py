"""Database faults, as a user meets them through the real ``torcs-lab`` command: each
is one line naming the database and what to do, never a traceback, never a password.
Commands that only read never create a database; commands that write create one and
say so. Input is checked before anything is queued.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fault_helpers import Lab, error_line, free_tcp_port, one_line, run_info

pytestmark = pytest.mark.faults

READ_ONLY_COMMANDS = [("runs",), ("show", "run1")]  # (export, compare, report: the same open)


def _sqlite(tmp_path: Path, *parts: str) -> str:
    return f"sqlite:///{tmp_path.joinpath(*parts)}"


@pytest.mark.sqlite_only
@pytest.mark.parametrize("command", READ_ONLY_COMMANDS, ids=lambda c: c[0])
def test_read_only_commands_never_create_a_sqlite_database(tmp_path: Path,
                                                           command: tuple[str, ...]) -> None:
    url = _sqlite(tmp_path, "typo", "torcs-lab.db")
    lab = Lab(tmp_path, url)
    res = lab.cli(*command)
    error_line(res, "no results database at", "typo", "nothing was created")
    assert not (tmp_path / "typo").exists()


def test_read_only_commands_never_create_a_postgresql_database(pg_server,  # noqa: ANN001
                                                               tmp_path: Path) -> None:
    url = pg_server.url("never_made")
    lab = Lab(tmp_path, url)
    res = lab.cli("runs")
    error_line(res, "no database 'never_made'", f"127.0.0.1:{pg_server.port}")
    assert pg_server.password not in res.stdout + res.stderr
    with pg_server.admin() as conn:
        assert conn.execute("SELECT 1 FROM pg_database WHERE datname = 'never_made'"
                            ).fetchone() is None


@pytest.mark.sqlite_only
def test_writing_commands_create_a_sqlite_database_and_say_so(tmp_path: Path) -> None:
    url = _sqlite(tmp_path, "new", "folder", "x.db")
    lab = Lab(tmp_path, url)
    res = lab.cli("queue", "fault", exp=True)
    assert res.returncode == 0, res.stderr
    one_line(res.stdout + res.stderr, "created a new results database", "x.db")
    assert (tmp_path / "new" / "folder" / "x.db").is_file()
    res = lab.cli("queue", "fault", exp=True)  # the second time: nothing to announce
    assert "created" not in res.stdout + res.stderr


def test_writing_commands_create_a_postgresql_database_and_say_so(pg_server,  # noqa: ANN001
                                                                  tmp_path: Path) -> None:
    url = pg_server.url("made_by_queue")
    lab = Lab(tmp_path, url)
    try:
        res = lab.cli("queue", "fault", exp=True)
        assert res.returncode == 0, res.stderr
        out = res.stdout + res.stderr
        one_line(out, "created database 'made_by_queue'", f"127.0.0.1:{pg_server.port}")
        assert pg_server.password not in out
        assert run_info(url).status == "queued"
    finally:
        pg_server.drop("made_by_queue")


@pytest.mark.sqlite_only
def test_a_file_that_is_not_a_database(tmp_path: Path) -> None:
    path = tmp_path / "notes.db"
    path.write_text("these are my notes, not a database\n" * 50)
    lab = Lab(tmp_path, f"sqlite:///{path}")
    for args in (("runs",), ("queue", "fault")):
        res = lab.cli(*args, exp=args[0] == "queue")
        error_line(res, str(path), "is not a SQLite database")
    assert path.read_text().startswith("these are my notes")


@pytest.mark.parametrize("url", ["mysql://me@localhost/results", "foo://bar", "results.db"])
def test_an_unknown_or_malformed_url(tmp_path: Path, url: str) -> None:
    lab = Lab(tmp_path, url)
    for args in (("runs",), ("queue", "fault")):
        res = lab.cli(*args, exp=args[0] == "queue")
        line = error_line(res)
        assert "sqlite:///PATH" in line and "postgresql://" in line
    assert list(tmp_path.glob("*.db")) == []


BLOCK_PSYCOPG = """
import sys
sys.modules["psycopg"] = None  # as if the postgres extra was not installed
sys.modules["psycopg2"] = None
from torcs_lab.cli import main
sys.argv = ["torcs-lab", *sys.argv[1:]]
main()
"""


def test_the_postgresql_driver_missing(pg_server, pg_url: str, tmp_path: Path) -> None:  # noqa: ANN001
    lab = Lab(tmp_path, pg_url)
    res = subprocess.run([sys.executable, "-c", BLOCK_PSYCOPG, "runs", "--db", pg_url],
                         capture_output=True, text=True, env=lab.env(), timeout=60)
    error_line(res, "psycopg", "pip install 'torcs-lab[postgres]'")
    assert pg_server.password not in res.stderr


def test_the_postgresql_server_down(pg_server, tmp_path: Path) -> None:  # noqa: ANN001
    port = free_tcp_port()  # nothing listens there
    lab = Lab(tmp_path, pg_server.url("results", port=port))
    for args in (("runs",), ("queue", "fault")):
        res = lab.cli(*args, exp=args[0] == "queue")
        error_line(res, f"cannot reach the PostgreSQL server at 127.0.0.1:{port}",
                   "is it running")
        assert pg_server.password not in res.stdout + res.stderr


def test_a_wrong_postgresql_password(pg_server, tmp_path: Path) -> None:  # noqa: ANN001
    wrong = "not-the-password-42"
    lab = Lab(tmp_path, pg_server.url("postgres", password=wrong))
    res = lab.cli("runs")
    error_line(res, "refused the login of user 'postgres'", "password")
    assert wrong not in res.stdout + res.stderr


def test_db_upgrade_on_postgresql_prints_no_password(pg_server, pg_url: str,  # noqa: ANN001
                                                     tmp_path: Path) -> None:
    lab = Lab(tmp_path, pg_url)
    res = lab.cli("db", "upgrade")
    assert res.returncode == 0, res.stderr
    out = res.stdout + res.stderr
    assert pg_server.password not in out and "***" in out
    from torcs_lab.db.engine import head_revisions

    one_line(out, "empty -> " + ",".join(head_revisions()))
    res = lab.cli("db", "upgrade")
    assert "already current" in res.stdout
    assert pg_server.password not in res.stdout + res.stderr


BAD_INPUT = [
    (("--workers", "0"), "--workers"),
    (("--workers", "-2"), "--workers"),
    (("--seeds", "-1"), "--seeds"),
    (("--seeds", "0,x"), "--seeds"),
    (("--seeds", "1,1"), "--seeds"),
    (("--steps", "0"), "--steps"),
    (("--device", "tpu"), "--device"),
    (("--device", "cuda"), "--device"),
    (("--db", "foo://x"), "foo"),
]


@pytest.mark.sqlite_only
@pytest.mark.parametrize(("args", "named"), BAD_INPUT, ids=lambda a: " ".join(a)
                         if isinstance(a, tuple) else a)
def test_bad_input_is_refused_before_anything_is_queued(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: tuple, named: str) -> None:
    """In-process (what is checked is the command's own validation, before any work)."""
    from typer.testing import CliRunner

    from torcs_lab.cli import app

    if args == ("--device", "cuda"):
        import torch

        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA: --device cuda is valid here")
    lab = Lab(tmp_path, _sqlite(tmp_path, "results", "torcs-lab.db"))
    monkeypatch.setenv("TORCS_LAB_RESULTS", str(tmp_path / "results"))
    monkeypatch.delenv("TORCS_LAB_DB", raising=False)
    db = [] if args[0] == "--db" else ["--db", lab.url]
    res = CliRunner().invoke(app, ["run", "fault", "--experiments", str(lab.toml), *db, *args])
    assert res.exit_code == 2, (res.output, res.exception)
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert named in res.stderr
    assert not (tmp_path / "results" / "torcs-lab.db").exists()  # nothing queued


@pytest.mark.torcs
def test_no_command_prints_a_password(pg_server, pg_url: str, tmp_path: Path,  # noqa: ANN001
                                      torcs_ready: None) -> None:
    lab = Lab(tmp_path, pg_url)
    outputs = []
    for args, exp in ((("queue", "fault"), True), (("run", "fault", "--steps", "100"), True),
                      (("runs",), False)):
        res = lab.cli(*args, exp=exp)
        outputs.append(res.stdout + res.stderr)
    pw = pg_server.password
    assert all(pw not in o for o in outputs), [o for o in outputs if pw in o]
    assert any("***" in o for o in outputs)
