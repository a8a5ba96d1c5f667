"""The sqlite3 reads of ``runs`` and ``show`` (``torcs_lab.db.direct``) give what the ORM
functions give, on real databases: the committed paper and beyond results (real runs,
evaluations, baselines) and a synthetic one with uneven bucket sizes; and they step aside
(None) wherever the usual way in must answer."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from torcs_lab.db import open_engine
from torcs_lab.db.direct import DirectReader, EngineReads, plain_sqlite_file
from torcs_lab.db.runinfo import RunNotFoundError

REPO = Path(__file__).parents[2]
REAL = [REPO / "results" / "paper" / "torcs-lab.db", REPO / "results" / "beyond" / "torcs-lab.db"]


def _same_reads(direct: DirectReader, orm: EngineReads) -> int:
    runs = orm.list_runs()
    assert direct.list_runs() == runs
    for info in runs:
        for filters in ({"experiment": info.experiment}, {"status": info.status},
                        {"variant": info.variant, "experiment": info.experiment}):
            assert direct.list_runs(**filters) == orm.list_runs(**filters), filters
        assert direct.get_run(info.name) == orm.get_run(info.name) == info
        assert direct.mean_of_last(info.id) == pytest.approx(orm.mean_of_last(info.id))
        assert direct.mean_of_last(info.id, 7) == pytest.approx(orm.mean_of_last(info.id, 7))
        for buckets in (1, 7, 60):
            assert direct.returns_downsampled(info.id, buckets) == pytest.approx(
                orm.returns_downsampled(info.id, buckets))
        assert direct.best_laps(info.id) == orm.best_laps(info.id)
        assert direct.lead_in_steps(info.id) == orm.lead_in_steps(info.id)
        assert direct.speed_limits(info.id) == orm.speed_limits(info.id)
        assert direct.evaluations_of(info.id) == orm.evaluations_of(info.id)
        for track in [*info.config_data["tracks"], *info.config_data["eval_tracks"]]:
            for car in (info.config_data["car"], None):
                assert direct.best_baseline_lap(track, car) == orm.best_baseline_lap(track, car)
    return len(runs)


@pytest.mark.parametrize("source", REAL, ids=lambda p: p.parent.name)
def test_direct_reads_equal_the_orm_on_real_results(source: Path, tmp_path: Path) -> None:
    path = tmp_path / "copy.db"
    shutil.copy(source, path)
    url = f"sqlite:///{path}"
    engine = open_engine(url)  # at head (migrates an older copy first)
    direct = DirectReader.open(url)
    assert direct is not None
    try:
        assert _same_reads(direct, EngineReads(engine)) >= 8
        with pytest.raises(RunNotFoundError, match="no run run9999"):
            direct.get_run("run9999")
    finally:
        direct.close()
        engine.dispose()


def test_direct_reads_equal_the_orm_on_a_synthetic_database(tmp_path: Path) -> None:
    from torcs_lab.db.bench import build_synthetic_db

    url = f"sqlite:///{tmp_path / 'synthetic.db'}"
    build_synthetic_db(url, runs=4, episodes=1_237)  # buckets of 21 and 20 episodes
    engine = open_engine(url)
    direct = DirectReader.open(url)
    assert direct is not None
    try:
        assert _same_reads(direct, EngineReads(engine)) == 4
        assert len(direct.returns_downsampled(1, 60)) == 60
    finally:
        direct.close()
        engine.dispose()


def test_direct_reader_steps_aside(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from torcs_lab.db.engine import downgrade

    assert DirectReader.open(f"sqlite:///{tmp_path / 'missing.db'}") is None
    assert not (tmp_path / "missing.db").exists()  # nothing created
    assert DirectReader.open("postgresql+psycopg://u@127.0.0.1:9/x") is None
    not_a_db = tmp_path / "text.db"
    not_a_db.write_text("not sqlite")
    assert DirectReader.open(f"sqlite:///{not_a_db}") is None
    old = tmp_path / "old.db"
    engine = open_engine(f"sqlite:///{old}", create=True)
    downgrade(engine, "-1")  # a database that needs a migration: the engine does it
    engine.dispose()
    assert DirectReader.open(f"sqlite:///{old}") is None
    open_engine(f"sqlite:///{old}").dispose()
    reader = DirectReader.open(f"sqlite:///{old}")
    assert reader is not None and reader.list_runs() == []
    reader.close()
    monkeypatch.setenv("TORCS_LAB_DB", f"sqlite:///{old}")
    reader = DirectReader.open(None)  # --db not given: $TORCS_LAB_DB, as everywhere
    assert reader is not None and reader.path == old
    reader.close()
    for url, path in (("sqlite:///rel/a.db", Path("rel/a.db")), ("sqlite:////abs/a.db",
                      Path("/abs/a.db")), ("sqlite:///a.db?mode=ro", None),
                      ("sqlite://", None), ("sqlite:///:memory:", None),
                      ("postgresql://h/db", None)):
        assert plain_sqlite_file(url) == path, url
