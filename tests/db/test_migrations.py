"""Alembic migrations on a real SQLite file and a real PostgreSQL database (the server
tests/conftest.py starts): empty -> head, upgrade from the previous revision keeping data,
0004's run uids (up and down, episodes kept), models match head, concurrent first opens,
SQLite pragmas (SQLite only)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

from torcs_lab.db import open_engine, upgrade
from torcs_lab.db.engine import alembic_config, current_revisions, downgrade, head_revisions
from torcs_lab.db.models import Base

HEAD = sorted(p.stem.split("_")[0] for p in (Path(__file__).parents[2] / "migrations" /
                                              "versions").glob("0*.py"))[-1]
"""The newest revision: the migrations folder's highest-numbered file."""


def _url(tmp_path: Path, name: str = "t.db") -> str:
    return f"sqlite:///{tmp_path / name}"


def test_empty_database_migrates_to_head_and_matches_models(db_url: str) -> None:
    engine = open_engine(db_url)
    assert current_revisions(engine) == head_revisions() == (HEAD,)
    tables = set(inspect(engine).get_table_names())
    assert {
        "experiments",
        "runs",
        "episodes",
        "evaluations",
        "baselines",
        "alembic_version",
    } <= tables
    with engine.connect() as conn:
        diff = compare_metadata(
            MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata
        )
    assert diff == []
    assert upgrade(engine) is False  # current: a version check, nothing runs


def test_upgrade_from_previous_revision_keeps_data(db_url: str) -> None:
    url = db_url
    engine = open_engine(url, migrate=False)
    with engine.begin() as conn:
        cfg = alembic_config(url)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
    assert current_revisions(engine) == ("0001",)
    assert "baselines" not in inspect(engine).get_table_names()
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO experiments (name, description, created) "
                "VALUES ('old', '', '2026-01-01 00:00:00')"
            )
        )
    engine.dispose()

    engine = open_engine(url)  # opening migrates
    assert current_revisions(engine) == (HEAD,)
    insp = inspect(engine)
    assert "baselines" in insp.get_table_names()
    assert "ix_runs_status" in {ix["name"] for ix in insp.get_indexes("runs")}
    with engine.connect() as conn:
        assert conn.scalar(text("SELECT name FROM experiments")) == "old"


def test_downgrade_and_upgrade_again(db_url: str) -> None:
    engine = open_engine(db_url)
    downgrade(engine, "0001")
    assert current_revisions(engine) == ("0001",)
    assert "baselines" not in inspect(engine).get_table_names()
    assert upgrade(engine) is True
    assert current_revisions(engine) == (HEAD,)


@pytest.mark.sqlite_only
def test_sqlite_runs_in_wal_with_a_busy_timeout(tmp_path: Path) -> None:
    engine = open_engine(_url(tmp_path))
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 10_000
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1


def test_processes_opening_a_new_database_at_once_all_succeed(db_url: str) -> None:
    url = db_url
    code = (
        "import sys; from torcs_lab.db import open_engine; "
        "from torcs_lab.db.engine import current_revisions; "
        "print(current_revisions(open_engine(sys.argv[1]))[0])"
    )
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, url],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [o[1] for o in outs]
    assert [o[0].strip() for o in outs] == [HEAD] * 3


@pytest.mark.sqlite_only
def test_db_url_from_environment(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from torcs_lab.db import resolve_db_url

    monkeypatch.setenv("TORCS_LAB_DB", _url(tmp_path, "env.db"))
    assert resolve_db_url(None).endswith("env.db")
    assert resolve_db_url("sqlite:///x.db") == "sqlite:///x.db"
    open_engine()
    assert (tmp_path / "env.db").exists()


def test_migrations_render_for_postgresql() -> None:
    """The shared-database dialect: every revision compiles to PostgreSQL DDL (offline
    mode; no server here)."""
    import io

    cfg = alembic_config("postgresql://user@host/torcs")
    buf = io.StringIO()
    cfg.output_buffer = buf
    command.upgrade(cfg, "head", sql=True)
    sql = buf.getvalue()
    for table in ("experiments", "runs", "episodes", "evaluations", "baselines"):
        assert f"CREATE TABLE {table}" in sql
    assert "CREATE INDEX ix_runs_status ON runs (status)" in sql
    assert f"UPDATE alembic_version SET version_num='{HEAD}'" in sql


_EPISODE_SQL = (
    "INSERT INTO episodes (run_id, episode_index, global_step, track, episode_return, "
    "length, termination, distance_m, laps, mean_speed_kmh, damage, wall_s, reward_weights, "
    "created) VALUES (:r, :i, :i * 100, 'g-track-1', 1.5, 100, 'time_limit', 10, 0, 20, 0, "
    "0.1, '{}', '2026-01-01 00:00:00')"
)


def _old_runs(engine) -> None:  # type: ignore[no-untyped-def]
    """Two runs with three episodes each, written as revision 0003 stores them."""
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO experiments (name, description, created) "
                          "VALUES ('old', '', '2026-01-01 00:00:00')"))
        for rid in (1, 2):
            conn.execute(text(
                "INSERT INTO runs (id, experiment_id, variant, seed, status, config, "
                "config_hash, steps, created, attempts, checkpoint_dir, resume, "
                "cancel_requested, steps_done) VALUES (:r, 1, 'v', :r, 'done', '{}', 'h', "
                "300, '2026-01-01 00:00:00', 1, :d, false, false, 300)"),
                {"r": rid, "d": f"/somewhere/runs/run{rid}"})
            for i in range(3):
                conn.execute(text(_EPISODE_SQL), {"r": rid, "i": i})


def test_0004_gives_every_run_a_unique_id_and_keeps_its_episodes(db_url: str) -> None:
    engine = open_engine(db_url, migrate=False)
    upgrade(engine, "0003")
    _old_runs(engine)
    upgrade(engine)
    assert current_revisions(engine) == (HEAD,)
    with engine.connect() as conn:
        uids = [u for (u,) in conn.execute(text("SELECT uid FROM runs ORDER BY id"))]
        assert conn.scalar(text("SELECT count(*) FROM episodes")) == 6
        dirs = [d for (d,) in conn.execute(text("SELECT checkpoint_dir FROM runs ORDER BY id"))]
    assert len(set(uids)) == 2 and all(len(u) == 32 and int(u, 16) >= 0 for u in uids)
    assert dirs == ["/somewhere/runs/run1", "/somewhere/runs/run2"]  # left as recorded
    assert "ux_runs_uid" in {ix["name"] for ix in inspect(engine).get_indexes("runs")}

    # down again: the column goes, nothing else (no table rebuild cascading into episodes)
    downgrade(engine, "0003")
    assert "uid" not in {c["name"] for c in inspect(engine).get_columns("runs")}
    with engine.connect() as conn:
        assert conn.scalar(text("SELECT count(*) FROM episodes")) == 6
        assert conn.scalar(text("SELECT count(*) FROM runs")) == 2
    assert upgrade(engine) is True
    with engine.connect() as conn:
        assert conn.scalar(text("SELECT count(DISTINCT uid) FROM runs")) == 2
        assert conn.scalar(text("SELECT count(*) FROM episodes")) == 6


def test_new_runs_get_their_own_uid(db_url: str) -> None:
    from torcs_lab.common.config import RunConfig
    from torcs_lab.experiments.folders import run_uid
    from torcs_lab.experiments.loader import PlannedRun
    from torcs_lab.experiments.queue import queue_runs

    engine = open_engine(db_url)
    cfg = RunConfig(steps=100, tracks=["g-track-1"])
    ids = queue_runs(engine, [PlannedRun("e", "v", s, cfg) for s in (0, 1)]).queued
    uids = [run_uid(engine, i) for i in ids]
    assert len(set(uids)) == 2 and all(u and len(u) == 32 for u in uids)


def test_heads_read_off_the_files_equal_alembics() -> None:
    """Start-up reads the head revision off the migration files (no Alembic import); it
    must be what Alembic itself says."""
    from alembic.script import ScriptDirectory

    from torcs_lab.db.engine import alembic_config
    from torcs_lab.db.location import heads_from_files

    assert heads_from_files() == tuple(sorted(ScriptDirectory.from_config(
        alembic_config()).get_heads())) == (HEAD,)
