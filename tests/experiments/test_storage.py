"""``--storage``: checkpoints in a folder or in an object store (pyarrow.fs), recorded per
run. No Ray here: the local executor uses the same storage code as the Ray executor's
tasks. ``file://`` URIs stand in for an object store: they go through the same path as
``s3://`` (a scratch folder on the node, numbered snapshots, ``CURRENT``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlalchemy import select

from torcs_lab import db
from torcs_lab.db.models import Run
from torcs_lab.experiments.context import StopFlag
from torcs_lab.experiments.loader import load_experiments
from torcs_lab.experiments.queue import queue_runs
from torcs_lab.experiments.runner import run_worker
from torcs_lab.experiments.storage import (
    CURRENT,
    RemoteFolder,
    Storage,
    StorageError,
    parse_storage,
)

STANDIN = f"{Path(__file__).with_name('standin_trainer.py')}:StandInTrainer"


def test_parse_storage(tmp_path: Path) -> None:
    assert parse_storage(None) == Storage()
    st = parse_storage(str(tmp_path / "ckpt"))
    assert st.root == (tmp_path / "ckpt").resolve() and st.root.is_dir() and st.uri is None
    uri = f"file://{tmp_path}/store"
    st = parse_storage(uri)
    assert st.uri == uri and st.root is None
    assert st.location(3, "ab" * 16) == f"{uri}/run3-abababababab"
    with pytest.raises(StorageError, match="--storage nosuch://x"):
        parse_storage("nosuch://x")
    (tmp_path / "a-file").write_text("")
    with pytest.raises(StorageError, match="cannot make the folder"):
        parse_storage(str(tmp_path / "a-file" / "sub"))


def test_snapshots_keep_the_two_newest_and_current_names_a_complete_one(
        tmp_path: Path) -> None:
    local = tmp_path / "local"
    local.mkdir()
    remote = RemoteFolder(f"file://{tmp_path}/store/run1-x")
    assert remote.current() is None
    (local / "latest.pt").write_bytes(b"one")
    (local / "latest.state.json").write_text('{"episode": 2}')
    (local / "best.pt").write_bytes(b"best")
    (local / ".latest.pt.tmp").write_bytes(b"half written")  # never uploaded
    assert remote.changed(local) and remote.upload(local) == 0
    assert not remote.changed(local)
    for i, text in enumerate(["two", "three"], start=1):
        (local / "previous.pt").write_bytes((local / "latest.pt").read_bytes())
        (local / "latest.pt").write_bytes(text.encode())
        (local / "latest.state.json").write_text(json.dumps({"episode": 2 + 2 * i}))
        assert remote.upload(local) == i
    store = tmp_path / "store" / "run1-x"
    assert (store / CURRENT).read_text().strip() == "2"
    assert sorted(p.name for p in (store / "snapshots").iterdir()) == ["000001", "000002"]
    assert sorted(p.name for p in (store / "snapshots" / "000002").iterdir()) == [
        "best.pt", "latest.pt", "latest.state.json"]  # unchanged best.pt copied over

    fresh = RemoteFolder(f"file://{tmp_path}/store/run1-x")
    out = tmp_path / "elsewhere"
    assert fresh.download(out) == 2
    assert (out / "latest.pt").read_bytes() == b"three"
    assert (out / "previous.pt").read_bytes() == b"two"  # the snapshot before
    assert json.loads((out / "previous.state.json").read_text()) == {"episode": 4}
    assert (out / "best.pt").read_bytes() == b"best"
    assert not fresh.changed(out)
    fresh.delete()
    assert not store.exists()


def test_a_run_in_an_object_store_resumes_from_its_snapshot(
        db_url: str, mini_toml: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped after a few episodes, then resumed by another worker: the checkpoint comes
    back from the store (not from a folder), the episodes before it stay, none is
    missing or doubled, and the run records the store as its checkpoint location."""
    uri = f"file://{tmp_path}/bucket/prefix"
    storage = parse_storage(uri)
    engine = db.open_engine(db_url)
    exp = load_experiments(mini_toml, check_tracks=False).get("mini")
    queue_runs(engine, exp.runs(variants=["a"], seeds=[0]))
    log = tmp_path / "standin.log"
    monkeypatch.setenv("STANDIN_LOG", str(log))
    monkeypatch.setenv("TORCS_LAB_CACHE", str(tmp_path / "cache"))  # the scratch folders
    monkeypatch.setenv("STANDIN_EPISODE_S", "0.25")  # progress events come at most 5/s
    stop = StopFlag()

    def sink(ev: dict) -> None:  # stop once three episodes are in
        if ev.get("type") == "progress" and ev["fields"].get("episode", 0) >= 3:
            stop.set()

    first = run_worker(db_url, trainer_spec=STANDIN, storage=storage, sink=sink, stop=stop)
    assert first.finished == {1: "cancelled"}
    with engine.connect() as conn:
        cdir = conn.scalar(select(Run.checkpoint_dir).where(Run.id == 1))
    assert cdir.startswith(uri + "/run1-")
    store = Path(cdir.removeprefix("file://"))
    seq = (store / CURRENT).read_text().strip()
    state = json.loads((store / "snapshots" / f"{int(seq):06d}" /
                        "standin-checkpoint.json").read_text())
    kept = db.episodes_frame(engine, [1])
    assert len(kept) == state["next_episode"] >= 3
    assert list((tmp_path / "cache" / "scratch").iterdir()) == []  # gone once uploaded

    res = queue_runs(engine, exp.runs(variants=["a"], seeds=[0]), resume=True)
    assert res.queued == [1]
    monkeypatch.setenv("STANDIN_EPISODE_S", "0")
    second = run_worker(db_url, trainer_spec=STANDIN, storage=Storage())  # --storage ignored
    assert second.finished == {1: "done"}
    assert f"resumed {state['next_episode']}" in log.read_text()
    df = db.episodes_frame(engine, [1])
    assert df["index"].tolist() == list(range(6))
    before = kept.set_index("index")["created"]
    after = df.set_index("index")["created"]
    assert (after.loc[before.index] == before).all()  # the episodes before it: same rows
    with engine.connect() as conn:
        assert conn.scalar(select(Run.checkpoint_dir).where(Run.id == 1)) == cdir


def test_storage_folder_for_the_local_executor(db_url: str, mini_toml: Path,
                                               tmp_path: Path) -> None:
    engine = db.open_engine(db_url)
    exp = load_experiments(mini_toml, check_tracks=False).get("mini")
    queue_runs(engine, exp.runs(variants=["b"], seeds=[1]))
    shared = tmp_path / "shared"
    assert run_worker(db_url, trainer_spec=STANDIN,
                      storage=parse_storage(str(shared))).finished == {1: "done"}
    info = db.get_run(engine, 1)
    assert info.checkpoint_dir is not None and info.checkpoint_dir.parent == shared.resolve()
    assert (info.checkpoint_dir / "standin-checkpoint.json").exists()
    assert json.loads((info.checkpoint_dir / "run.json").read_text())["run"] == "run1"
