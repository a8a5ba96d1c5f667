"""The queue with real worker processes and the stand-in trainer (no TORCS here: the
simulator is not what these tests are about)."""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from sqlalchemy import select, update

from torcs_lab import db
from torcs_lab.db.models import Run
from torcs_lab.experiments.loader import load_experiments
from torcs_lab.experiments.queue import cancel_run, claim_next, queue_runs, requeue_stale
from torcs_lab.experiments.runner import provenance, run_runs, run_worker
from torcs_lab.experiments.workers import (
    display_status,
    new_worker_id,
    parse_worker_id,
    worker_state,
)

STANDIN = f"{Path(__file__).with_name('standin_trainer.py')}:StandInTrainer"
WORKER = """
import json, sys
from torcs_lab.experiments.runner import run_worker
print("ready", flush=True)
s = run_worker(sys.argv[1], **json.loads(sys.argv[2]))
print(json.dumps({"finished": s.finished, "interrupted": s.interrupted}))
"""


def _worker(url: str, env: dict[str, str], **kwargs: object) -> subprocess.Popen[str]:
    kwargs.setdefault("trainer_spec", STANDIN)
    return subprocess.Popen(
        [sys.executable, "-c", WORKER, url, json.dumps(kwargs)],
        env={**os.environ, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(pred, timeout: float = 60.0, what: str = "condition") -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _queue_mini(url: str, mini_toml: Path, **kw: object) -> list[int]:
    exp = load_experiments(mini_toml).get("mini")
    return queue_runs(db.open_engine(url), exp.runs(**kw)).todo  # type: ignore[arg-type]


def test_queue_skips_done_and_requeues_failed(db_url: str, mini_toml: Path, standin: str) -> None:
    ids = _queue_mini(db_url, mini_toml, variants=["a"])
    assert ids == [1, 2]
    assert _queue_mini(db_url, mini_toml, variants=["a"]) == [1, 2]  # still queued: same rows
    engine = db.open_engine(db_url)
    finished = run_worker(db_url, run_ids=[1])
    assert finished.finished == {1: "done"}
    res = queue_runs(engine, load_experiments(mini_toml).get("mini").runs(variants=["a"]))
    assert res.done == [1] and res.waiting == [2] and res.queued == []
    with engine.begin() as c:
        c.execute(update(Run).where(Run.id == 2).values(status="failed", error="boom"))
    res = queue_runs(
        engine, load_experiments(mini_toml).get("mini").runs(variants=["a"]), resume=True
    )
    assert res.queued == [2]
    info = db.get_run(engine, 2)
    assert info.status == "queued" and info.error is None
    # A scaled-down run is a different config: queued as a new run, with a note.
    res = queue_runs(
        engine, load_experiments(mini_toml).get("mini").runs(variants=["a"], steps=2000)
    )
    assert res.queued == [3, 4]
    assert "6000 -> 2000" in (db.get_run(engine, 3).note or "")


def test_claim_is_exclusive(db_url: str, mini_toml: Path) -> None:
    _queue_mini(db_url, mini_toml)
    engine = db.open_engine(db_url)
    claimed = [claim_next(engine, f"w{i}") for i in range(6)]
    assert claimed == [1, 2, 3, 4, None, None]
    assert [r.worker_id for r in db.list_runs(engine)] == ["w0", "w1", "w2", "w3"]


def test_two_worker_processes_never_take_the_same_run(db_url: str, tmp_path: Path) -> None:
    toml = tmp_path / "many.toml"
    toml.write_text("""
[defaults]
steps = 2000
seeds = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
episode = { kind = "constant", max_steps = 1000 }
[experiments.many]
""")
    exp = load_experiments(toml).get("many")
    engine = db.open_engine(db_url)
    log = tmp_path / "standin.log"
    env = {"STANDIN_LOG": str(log), "STANDIN_EPISODE_S": "0.05"}
    # Both workers poll an empty queue first, so that both are racing for every run.
    procs = [_worker(db_url, env, wait=True, poll_s=0.02) for _ in range(2)]
    for p in procs:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    ids = queue_runs(engine, exp.runs()).todo
    assert len(ids) == 10
    _wait_for(
        lambda: {r.status for r in db.list_runs(engine)} == {"done"},
        timeout=120,
        what="all runs done",
    )
    for p in procs:
        p.send_signal(signal.SIGINT)
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    starts = [line.split() for line in log.read_text().splitlines() if line.endswith("start")]
    per_run = Counter(int(run) for run, _pid, _ev in starts)
    assert sorted(per_run) == ids and set(per_run.values()) == {1}
    assert len({pid for _r, pid, _e in starts}) == 2  # both workers did work
    runs = db.list_runs(db.open_engine(db_url))
    assert {r.status for r in runs} == {"done"} and {r.attempts for r in runs} == {1}
    assert len({r.worker_id for r in runs}) == 2
    # the tree's commit, or None in a copy without .git: what provenance() finds either way
    commit = provenance()["git_commit"]
    assert all(r.host and r.git_commit == commit for r in runs)


def test_killed_workers_run_is_requeued_at_once_and_resumes(
    db_url: str, mini_toml: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """kill -9 of a worker: its process is gone from this machine, so its run is re-queued
    at once (no heartbeat timeout) to resume from its checkpoint; the episodes up to the
    checkpoint stay as they were, the later ones are replaced."""
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    log = tmp_path / "standin.log"
    p = _worker(db_url, {"STANDIN_EPISODE_S": "0.4", "STANDIN_LOG": str(log)}, heartbeat_s=30)
    _wait_for(lambda: db.episode_count(engine, 1) >= 3, what="three episodes")
    assert db.get_run(engine, 1).status == "running"
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=30)
    info = db.get_run(engine, 1)
    assert display_status(info.status, info.worker_id, info.started, info.heartbeat) == "stale"
    before = db.episodes_frame(engine, [1])
    assert requeue_stale(engine, stale_after_s=3600) == [(1, "queued")]
    info = db.get_run(engine, 1)
    assert info.status == "queued" and "died (its process is gone)" in (info.error or "")
    monkeypatch.setenv("STANDIN_LOG", str(log))
    summary = run_worker(db_url, trainer_spec=STANDIN)
    assert summary.finished == {1: "done"}
    info = db.get_run(engine, 1)
    assert info.attempts == 2 and info.error is None and info.steps_done == 6000
    after = db.episodes_frame(engine, [1])
    assert after["index"].tolist() == list(range(6))  # contiguous, none twice
    resumed_at = int(log.read_text().split(f"{os.getpid()} resumed ")[1].split()[0])
    assert resumed_at == 2  # the stand-in checkpoints every 2 episodes
    kept = before[before["index"] < resumed_at]
    assert after[after["index"] < resumed_at]["created"].tolist() == kept["created"].tolist()


def test_a_silent_worker_of_another_machine_goes_stale_and_resumes(
    db_url: str, mini_toml: Path
) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    assert claim_next(engine, "elsewhere:4242:abcdef:0badf00d") == 1
    info = db.get_run(engine, 1)
    assert display_status(info.status, info.worker_id, info.started, info.heartbeat) == "running"
    assert requeue_stale(engine, stale_after_s=60) == []  # fresh heartbeat: alive elsewhere
    time.sleep(0.3)
    assert requeue_stale(engine, stale_after_s=0.1) == [(1, "queued")]
    with engine.connect() as c:
        assert c.scalar(select(Run.resume).where(Run.id == 1)) is True


def test_queue_with_resume_right_after_a_kill_revives_the_run(
    db_url: str, mini_toml: Path
) -> None:
    """`torcs-lab run EXP --resume` straight after a kill -9: not "already running"."""
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    p = _worker(db_url, {"STANDIN_EPISODE_S": "0.4"}, heartbeat_s=30)
    _wait_for(lambda: db.episode_count(engine, 1) >= 1, what="an episode")
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=30)
    exp = load_experiments(mini_toml).get("mini")
    res = queue_runs(engine, exp.runs(variants=["a"], seeds=[0]))  # even without --resume
    assert res.revived == [1] and res.queued == [1] and res.waiting == []
    assert "its worker" in res.messages[0] and "re-queued to resume" in res.messages[0]
    with engine.connect() as c:
        assert c.scalar(select(Run.resume).where(Run.id == 1)) is True
    # a queued run keeps its resume flag when queued again without --resume
    assert queue_runs(engine, exp.runs(variants=["a"], seeds=[0])).waiting == [1]
    with engine.connect() as c:
        assert c.scalar(select(Run.resume).where(Run.id == 1)) is True


def test_worker_ids_name_the_process(db_url: str) -> None:
    wid = new_worker_id()
    assert worker_state(wid) == "alive"
    ref = parse_worker_id(wid)
    assert ref is not None and ref.pid == os.getpid() and ref.space
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    assert worker_state(wid.replace(f":{os.getpid()}:", f":{dead}:")) == "dead"
    assert worker_state("ghost") == "unknown"
    assert worker_state(f"otherhost:{dead}:abcdef:12345678") == "unknown"


def test_stale_run_fails_after_max_attempts(db_url: str, mini_toml: Path) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    assert claim_next(engine, "ghost") == 1
    with engine.begin() as c:
        c.execute(update(Run).values(attempts=3))
    time.sleep(0.3)
    assert requeue_stale(engine, stale_after_s=0.1, max_attempts=3) == [(1, "failed")]
    assert "gave up after 3 attempts" in (db.get_run(engine, 1).error or "")


def test_sigint_cancels_cleanly_and_resume_continues(
    db_url: str, mini_toml: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    log = tmp_path / "standin.log"
    p = _worker(db_url, {"STANDIN_EPISODE_S": "0.4", "STANDIN_LOG": str(log)})
    _wait_for(lambda: db.episode_count(engine, 1) >= 3, what="three episodes")
    p.send_signal(signal.SIGINT)
    out, errtext = p.communicate(timeout=60)
    assert p.returncode == 0, errtext
    assert json.loads(out.splitlines()[-1]) == {"finished": {"1": "cancelled"}, "interrupted": True}
    info = db.get_run(engine, 1)
    kept = db.episode_count(engine, 1)
    assert info.status == "cancelled" and kept >= 3 and info.finished is not None
    assert (info.checkpoint_dir / "standin-checkpoint.json").exists()

    exp = load_experiments(mini_toml).get("mini")
    res = queue_runs(engine, exp.runs(variants=["a"], seeds=[0]), resume=True)
    assert res.queued == [1]
    monkeypatch.setenv("STANDIN_LOG", str(log))
    assert run_worker(db_url, trainer_spec=STANDIN).finished == {1: "done"}
    assert f"1 {p.pid} start" in log.read_text()
    assert f"1 {os.getpid()} resumed {kept}" in log.read_text()
    df = db.episodes_frame(engine, [1])
    assert df["index"].tolist() == list(range(6))  # no gap, no duplicate
    assert (df["global_step"] == df["index"] * 1000).all()


def test_restart_without_resume_drops_the_old_attempt(db_url: str, mini_toml: Path) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    cancel_run(engine, 1)
    assert db.get_run(engine, 1).status == "cancelled"
    exp = load_experiments(mini_toml).get("mini")
    assert queue_runs(engine, exp.runs(variants=["a"], seeds=[0])).queued == [1]
    assert run_worker(db_url, trainer_spec=STANDIN).finished == {1: "done"}
    assert db.episode_count(engine, 1) == 6


def test_cancel_of_a_running_run_stops_it(db_url: str, mini_toml: Path) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"], seeds=[0])
    engine = db.open_engine(db_url)
    p = _worker(db_url, {"STANDIN_EPISODE_S": "0.3"}, heartbeat_s=0.2)
    _wait_for(lambda: db.episode_count(engine, 1) >= 1, what="an episode")
    assert cancel_run(engine, 1) == "cancel requested"
    p.communicate(timeout=60)
    assert db.get_run(engine, 1).status == "cancelled"
    assert 1 <= db.episode_count(engine, 1) < 6


def test_trainer_failure_marks_run_failed_and_worker_goes_on(
    db_url: str, mini_toml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _queue_mini(db_url, mini_toml, variants=["a"])
    monkeypatch.setenv("STANDIN_FAIL_RUN", "1")
    summary = run_worker(db_url, trainer_spec=STANDIN)
    assert summary.finished == {1: "failed", 2: "done"}
    assert "stand-in trainer asked to fail" in (db.get_run(db.open_engine(db_url), 1).error or "")


def test_run_runs_with_two_processes(db_url: str, mini_toml: Path) -> None:
    ids = _queue_mini(db_url, mini_toml)
    events: list[dict] = []
    finished = run_runs(db_url, ids, workers=2, trainer_spec=STANDIN, sink=events.append)
    assert finished == {i: "done" for i in ids}
    assert {e["run"] for e in events if e["type"] == "end"} == set(ids)
    prog = [e for e in events if e["type"] == "progress"]
    assert prog and all(e["total"] == 6000 for e in prog)
    assert all("worker" in e for e in events)  # they came from the worker processes


def test_ctrl_c_on_run_with_two_workers_cancels_both_runs(db_url: str, mini_toml: Path) -> None:
    ids = _queue_mini(db_url, mini_toml, variants=["a"])
    code = (
        "import sys; from torcs_lab.experiments.runner import run_runs; "
        "print(run_runs(sys.argv[1], [1, 2], workers=2, trainer_spec=sys.argv[2]))"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code, db_url, STANDIN],
        env={**os.environ, "STANDIN_EPISODE_S": "0.4"},
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    engine = db.open_engine(db_url)
    _wait_for(lambda: all(db.episode_count(engine, i) >= 1 for i in ids), what="both running")
    p.send_signal(signal.SIGINT)  # only the parent: it forwards one SIGINT to each worker
    out, errtext = p.communicate(timeout=60)
    assert p.returncode == 0, errtext
    assert ast.literal_eval(out.strip()) == {1: "cancelled", 2: "cancelled"}
    for i in ids:
        info = db.get_run(engine, i)
        assert info.status == "cancelled" and 1 <= db.episode_count(engine, i) < 6
