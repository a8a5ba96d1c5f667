"""The fault suite on real TORCS: each test breaks a run on purpose and checks that the
episodes recorded before the fault are unchanged, the run ends done with exactly its
step budget, no torcs-bin is left, and what the user reads is one clear line.

Runs are tiny (fault_helpers.FAULT_TOML: 600 steps, episodes of at most 100 steps,
a checkpoint every 2 episodes). ``reference`` is the same run never interrupted; a
resumed run must give exactly its episodes, bit for bit.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from datetime import UTC
from pathlib import Path

import pytest
from fault_helpers import (
    Lab,
    assert_done_with_budget,
    assert_kept,
    assert_no_torcs_left,
    best_checkpoint,
    episode_count,
    episodes,
    error_line,
    keys,
    kill_mid_episode,
    one_line,
    run_info,
    wait_for,
)

pytestmark = [pytest.mark.torcs, pytest.mark.faults]


def _checkpoint_state(lab: Lab, name: str = "latest") -> dict:
    cdir = run_info(lab.url).checkpoint_dir
    return json.loads((cdir / f"{name}.state.json").read_text())


def _interrupted(lab: Lab, sig: signal.Signals = signal.SIGINT, after: int = 3):  # noqa: ANN202
    """Start the run, signal it mid-episode; (episodes before, the process's output)."""
    proc = lab.start_run()
    before, out = kill_mid_episode(lab, proc, sig, after=after)
    return before, proc.returncode, out


# --------------------------------------------------------------------------- kill -9


def test_kill_9_mid_episode_then_resume_continues_at_once(lab: Lab, reference: list) -> None:
    before, code, _ = _interrupted(lab, signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert_no_torcs_left(lab)
    ckpt_episode = _checkpoint_state(lab)["episode"]
    assert 2 <= ckpt_episode <= len(before)
    runs = lab.cli("runs")
    assert runs.returncode == 0, runs.stderr
    assert "stale" in one_line(runs.stdout, "run1")  # not "running": its worker is gone

    t0 = time.time()
    res = lab.run("--resume")
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout + res.stderr
    one_line(out, "run1", "its worker", "died", "re-queued to resume")
    one_line(out, "resuming from its checkpoint at episode", f"episode {ckpt_episode},")
    info = run_info(lab.url)
    claimed = info.started.replace(tzinfo=UTC).timestamp()
    # within seconds of the command (a loaded machine included), not after the 120 s
    # heartbeat timeout
    assert claimed - t0 < 20, "the resumed run was claimed within seconds of the command"
    assert info.attempts == 2
    after = assert_done_with_budget(lab.url)
    assert_kept(before, after, ckpt_episode)  # up to the checkpoint: the very same rows
    assert keys(after) == reference  # and the rest replaced by exactly what it would be
    assert_no_torcs_left(lab)


# --------------------------------------------------------------------------- Ctrl-C


def test_sigint_then_resume_equals_no_interruption(lab: Lab, reference: list) -> None:
    before, code, out = _interrupted(lab, signal.SIGINT)
    assert code == 130, out
    one_line(out, "run1", "--resume")  # how to continue, in one line
    assert "Traceback" not in out
    stopped = episodes(lab.url)
    assert set(stopped["termination"]) <= {"time_limit", "turned", "off_road",
                                           "no_progress", "race_end"}  # no partial one
    info = run_info(lab.url)
    assert info.status == "cancelled" and info.steps_done == int(stopped["length"].sum())
    assert _checkpoint_state(lab)["episode"] == len(stopped)
    assert_no_torcs_left(lab)

    res = lab.run("--resume")
    assert res.returncode == 0, res.stdout + res.stderr
    one_line(res.stdout + res.stderr, "resuming from its checkpoint", f"episode {len(stopped)}")
    after = assert_done_with_budget(lab.url)
    assert_kept(before, after, len(before))
    assert keys(after) == reference  # bit for bit: as if never interrupted
    assert best_checkpoint(lab.url) == reference.best  # the same best checkpoint
    assert_no_torcs_left(lab)


# --------------------------------------------------------------------------- the simulator


def _started(pid: int) -> int:
    """When the process started (clock ticks since boot)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2:].split()[19])


def _state(pid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    return stat[stat.rindex(")") + 2:].split()[0]


def _break_torcs(lab: Lab, sig: signal.Signals, **env: str) -> tuple:
    """Freeze the torcs-bin driving the current episode, then (SIGKILL) kill it. It is the
    older one: the next race is launched ahead, when the current one starts, and idles
    until its reset. Frozen first so that a race ending just then (killed by the env at
    its episode's end) is noticed and another one picked."""
    proc = lab.start_run(**env)
    wait_for(lambda: episode_count(lab.url) >= 2, what="two episodes")
    time.sleep(0.1)
    before = episodes(lab.url)
    for _ in range(5):
        bins = wait_for(lab.torcs_bins, what="the run's torcs-bin")
        pid = min(bins, key=_started)
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.3)
        if _state(pid) == "T":
            break
        before = episodes(lab.url)
    else:
        raise AssertionError("could not freeze the race of the current episode")
    if sig != signal.SIGSTOP:
        os.kill(pid, sig)
    out, err = proc.communicate(timeout=180)
    return before, proc.returncode, out + err


def _lost_one_episode(out: str, after) -> None:  # noqa: ANN001
    """What a broken simulator costs: the episode it was driving ends as env_error (or,
    when it broke before the episode's first step, the episode is drawn again)."""
    line = one_line(out, "warning:", "TORCS failed in episode")
    assert "training goes on" in line or "drawing the episode again" in line
    assert ("env_error" in set(after["termination"])) == ("training goes on" in line)


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_torcs_bin_killed_mid_episode(lab: Lab, reference: list) -> None:
    before, code, out = _break_torcs(lab, signal.SIGKILL)
    assert code == 0, out
    after = assert_done_with_budget(lab.url)
    _lost_one_episode(out, after)
    assert_kept(before, after, len(before))
    assert keys(after)[:len(before)] == reference[:len(before)]
    assert_no_torcs_left(lab)


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_torcs_bin_frozen_past_the_timeout(lab: Lab, reference: list) -> None:
    # the env's step timeout, 10 s by default: 4 s here to keep the suite short
    before, code, out = _break_torcs(lab, signal.SIGSTOP, TORCS_LAB_TIMEOUT_S="4")
    assert code == 0, out
    after = assert_done_with_budget(lab.url)
    _lost_one_episode(out, after)
    assert "hung" in one_line(out, "warning:", "TORCS failed in episode")
    assert_kept(before, after, len(before))
    assert keys(after)[:len(before)] == reference[:len(before)]
    assert_no_torcs_left(lab)  # the frozen one too


PORT_COLLISION = """
import socket, sys
from torcs_lab.torcs import launcher
from torcs_lab.experiments.runner import run_worker
taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
taken.bind(("127.0.0.1", 0))
real, calls = launcher.free_udp_port, []
def collide():
    calls.append(1)
    return taken.getsockname()[1] if len(calls) <= 2 else real()
launcher.free_udp_port = collide
summary = run_worker(sys.argv[1])
print("finished", summary.finished, "collisions", min(len(calls), 2))
"""


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_a_port_collision(lab: Lab, reference: list) -> None:
    """The first two races are given a UDP port that another socket holds: each is
    launched again on another port; nothing is lost, nothing differs."""
    res = lab.cli("queue", "fault", exp=True)
    assert res.returncode == 0, res.stderr
    proc = subprocess.run([sys.executable, "-c", PORT_COLLISION, lab.url], capture_output=True,
                          text=True, timeout=180, env=lab.env(), cwd=lab.root)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "finished {1: 'done'} collisions 2" in proc.stdout
    assert "Traceback" not in proc.stderr
    after = assert_done_with_budget(lab.url)
    assert keys(after) == reference
    assert_no_torcs_left(lab)


# --------------------------------------------------------------------------- checkpoints


def _damage(path: Path, how: str) -> None:
    size = path.stat().st_size
    if how == "truncated":
        with open(path, "r+b") as f:
            f.truncate(size // 2)
    else:
        path.write_bytes(os.urandom(size))


@pytest.mark.parametrize(("db_url", "how"), [("sqlite", "truncated"),
                                             ("postgresql", "random-bytes")],
                         indirect=["db_url"])
def test_a_damaged_checkpoint(lab: Lab, reference: list, how: str) -> None:
    before, code, _ = _interrupted(lab, signal.SIGINT)
    assert code == 130
    cdir = run_info(lab.url).checkpoint_dir
    latest = cdir / "latest.pt"
    previous = _checkpoint_state(lab, "previous")["episode"]
    _damage(latest, how)

    ev = lab.cli("evaluate", "run1", "--checkpoint", "latest", "--no-figure")
    line = error_line(ev, str(latest), "damaged", "--checkpoint best")
    assert "weights_only" not in line and "previous.pt" in line

    res = lab.run("--resume")
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout + res.stderr
    warn = one_line(out, "warning:", str(latest), "damaged")
    assert "resuming from the previous checkpoint" in warn and f"(episode {previous}," in warn
    after = assert_done_with_budget(lab.url)
    assert_kept(before, after, min(previous, len(before)))
    assert keys(after) == reference
    assert_no_torcs_left(lab)


@pytest.mark.sqlite_only
def test_a_missing_checkpoint_with_resume_warns_then_starts_over(sqlite_lab: Lab,
                                                                 reference: list) -> None:
    lab = sqlite_lab
    _interrupted(lab, signal.SIGINT)
    cdir = run_info(lab.url).checkpoint_dir
    for f in cdir.glob("*.pt"):
        f.unlink()
    for f in cdir.glob("*.state.json"):
        f.unlink()
    res = lab.run("--resume")
    assert res.returncode == 0, res.stdout + res.stderr
    one_line(res.stdout + res.stderr, "warning:", "no checkpoint to resume from", "starting over")
    after = assert_done_with_budget(lab.url)
    assert keys(after) == reference
    assert_no_torcs_left(lab)


@pytest.mark.sqlite_only
def test_two_databases_in_one_folder(tmp_path: Path, torcs_ready: None) -> None:
    a = Lab(tmp_path, f"sqlite:///{tmp_path / 'results' / 'a.db'}")
    b = Lab(tmp_path, f"sqlite:///{tmp_path / 'results' / 'b.db'}")
    assert a.run("--steps", "200").returncode == 0
    a_dir = run_info(a.url).checkpoint_dir
    a_files = {p.name: p.read_bytes() for p in a_dir.iterdir()}
    a_eps = episodes(a.url)
    res = b.run("--seeds", "1", "--steps", "200")  # run1 of b.db: another agent
    assert res.returncode == 0, res.stdout + res.stderr
    b_dir = run_info(b.url).checkpoint_dir
    assert a_dir != b_dir and a_dir.parent == b_dir.parent
    assert {p.name: p.read_bytes() for p in a_dir.iterdir()} == a_files  # untouched
    assert_kept(a_eps, episodes(a.url), len(a_eps))
    assert_done_with_budget(a.url, steps=200)
    assert_done_with_budget(b.url, steps=200)

    ev = a.cli("evaluate", "run1", "--no-figure")
    assert ev.returncode == 0, ev.stdout + ev.stderr
    from torcs_lab import db

    engine = db.open_engine(a.url, create=False)
    rows = db.evaluations_frame(engine, [1])
    assert len(rows) == 1 and rows["checkpoint"][0].startswith(str(a_dir))

    # b's agent put into a's folder (what sharing runs/run1 did): refused, in one line
    for name in ("latest.pt", "latest.state.json"):
        shutil.copy(b_dir / name, a_dir / name)
    ev = a.cli("evaluate", "run1", "--no-figure")
    error_line(ev, "latest", "belongs to another run", "refusing")
    assert len(db.evaluations_frame(engine, [1])) == 1  # nothing stored under a's run
    engine.dispose()
    assert_no_torcs_left(a)


@pytest.mark.sqlite_only
def test_a_read_only_database(sqlite_lab: Lab, reference: list) -> None:
    """A read-only database file, then a read-only folder: `queue`/`run` refuse in one line
    and change nothing; `runs` still reads it; once writable, the run resumes."""
    lab = sqlite_lab
    before, code, _ = _interrupted(lab, signal.SIGINT)
    assert code == 130
    path = Path(lab.url.removeprefix("sqlite:///"))
    folder = path.parent
    prefix = _unprivileged()
    # (the -shm file is SQLite's shared memory: readers may touch it; the data may not)
    stamp = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()
             if p.is_file() and not p.name.endswith("-shm")}
    try:
        path.chmod(0o444)
        res = lab.cli("run", "fault", "--resume", exp=True, prefix=prefix)
        error_line(res, "read-only", str(path), "chmod u+w")
        res = lab.cli("runs", prefix=prefix)
        assert res.returncode == 0 and "run1" in res.stdout, res.stderr
        path.chmod(0o644)
        folder.chmod(0o555)
        res = lab.cli("run", "fault", "--resume", exp=True, prefix=prefix)
        error_line(res, "read-only folder", str(folder))
        res = lab.cli("runs", prefix=prefix)
        assert res.returncode == 0 and "run1" in res.stdout, res.stderr
    finally:
        folder.chmod(0o755)
        path.chmod(0o644)
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.is_file()
            and p.name in stamp} == stamp  # nothing was written
    res = lab.run("--resume")
    assert res.returncode == 0, res.stdout + res.stderr
    after = assert_done_with_budget(lab.url)
    assert_kept(before, after, len(before))
    assert keys(after) == reference
    assert_no_torcs_left(lab)


def _unprivileged() -> list[str]:
    """What makes a command obey file permissions: nothing for a normal user; for root,
    dropping the capabilities that let it write anyway."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: cannot make a file read-only to root")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--"]


# --------------------------------------------------------------------------- workers


def test_two_workers_racing(lab: Lab) -> None:
    res = lab.cli("queue", "fault", "--seeds", "0,1,2,3", "--steps", "150", exp=True)
    assert res.returncode == 0, res.stderr
    procs = [lab.start("worker") for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    from torcs_lab import db

    engine = db.open_engine(lab.url, create=False)
    runs = db.list_runs(engine)
    engine.dispose()
    assert [r.status for r in runs] == ["done"] * 4
    assert {r.attempts for r in runs} == {1}  # each claimed exactly once
    for r in runs:
        assert_done_with_budget(lab.url, r.id, steps=150)
    assert_no_torcs_left(lab)


LOCK_HOLDER = """
import sys, time
from torcs_lab import db
from torcs_lab.common.records import EpisodeRecord
from torcs_lab.db.engine import session_scope
engine = db.open_engine(sys.argv[1])
with session_scope(engine) as s:  # BEGIN IMMEDIATE: the write lock, held
    db.record_episode(s, 1, EpisodeRecord(999, 0, "g-track-1", 1.0, 1, "time_limit", 0.0,
                                          0, None, 0.0, 0.0, 0.0))
    print("locked", flush=True)
    time.sleep(600)
"""


@pytest.mark.sqlite_only
def test_a_worker_killed_while_it_holds_the_sqlite_write_lock(sqlite_lab: Lab,
                                                              reference: list) -> None:
    lab = sqlite_lab
    proc = lab.start_run()
    wait_for(lambda: episode_count(lab.url) >= 1, what="an episode")
    holder = subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, lab.url], text=True,
                              stdout=subprocess.PIPE, env=lab.env(), cwd=lab.root)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
    time.sleep(1.0)  # the run's next episode waits for the lock meanwhile
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, out + err
    assert time.monotonic() - t0 < 30  # went on at once, not after the 60 s busy timeout
    after = assert_done_with_budget(lab.url)
    assert 999 not in after["index"].tolist()  # the killed writer's transaction: gone
    assert keys(after) == reference
    assert_no_torcs_left(lab)

