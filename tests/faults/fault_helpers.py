"""Helpers of the fault suite: the real ``torcs-lab`` command in a subprocess (as a user
runs it), its torcs-bin processes found by a tag in their environment, episodes as
comparable rows, and what "one clear line" means.

The suite breaks things on purpose: kill -9, SIGINT, SIGSTOP, damaged files, read-only
files, locks. It uses the real TORCS, real SQLite files and the real PostgreSQL server
of tests/conftest.py, with tiny runs (600 steps, episodes of at most 100 steps).
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

CLI = str(Path(sys.executable).with_name("torcs-lab"))
STEPS = 600
FAULT_TOML = f"""
[defaults]
steps = {STEPS}
seeds = [0]
tracks = ["g-track-1"]
eval_tracks = ["g-track-1"]
eval_laps = 1
checkpoint_every = 2
episode = {{ kind = "constant", max_steps = 100 }}
agent = {{ warmup_steps = 50, buffer_size = 5000 }}

[experiments.fault]
description = "tiny runs for the fault suite"
"""

# What must be equal, bit for bit, between two runs of the same config (not wall time).
KEY_COLUMNS = ["index", "global_step", "track", "episode_return", "length", "termination",
               "distance_m", "laps", "best_lap_s", "mean_speed_kmh", "damage"]


class Lab:
    """One test's world: a results folder, an experiments file, a tag for its processes."""

    def __init__(self, root: Path, url: str) -> None:
        self.root = root
        self.url = url
        self.tag = secrets.token_hex(6)
        self.toml = root / "experiments.toml"
        self.toml.write_text(FAULT_TOML)
        (root / "results").mkdir(exist_ok=True)

    def env(self, **extra: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items()
               if k not in ("TORCS_LAB_DB", "TORCS_LAB_TRAINER", "TORCS_LAB_STALE_S")}
        env.update(TORCS_LAB_RESULTS=str(self.root / "results"), FAULT_TAG=self.tag,
                   COLUMNS="250", PYTHONWARNINGS="ignore")
        env.update(extra)
        return env

    def args(self, *args: str, db: bool = True, exp: bool = False) -> list[str]:
        out = [CLI, *args]
        if exp:
            out += ["--experiments", str(self.toml)]
        if db:
            out += ["--db", self.url]
        return out

    def cli(self, *args: str, db: bool = True, exp: bool = False, timeout: float = 240,
            prefix: list[str] | None = None, **env: str) -> subprocess.CompletedProcess[str]:
        """Run ``torcs-lab ARGS`` to its end."""
        return subprocess.run([*(prefix or []), *self.args(*args, db=db, exp=exp)],
                              capture_output=True, text=True, timeout=timeout,
                              env=self.env(**env), cwd=self.root)

    def start(self, *args: str, db: bool = True, exp: bool = False,
              **env: str) -> subprocess.Popen[str]:
        """Start ``torcs-lab ARGS`` in the background."""
        return subprocess.Popen(self.args(*args, db=db, exp=exp), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=self.env(**env),
                                cwd=self.root)

    def run(self, *args: str, **kw: Any) -> subprocess.CompletedProcess[str]:
        """``torcs-lab run fault ARGS`` to its end."""
        return self.cli("run", "fault", *args, exp=True, **kw)

    def start_run(self, *args: str, **env: str) -> subprocess.Popen[str]:
        return self.start("run", "fault", *args, exp=True, **env)

    def torcs_bins(self) -> list[int]:
        return tagged_processes(self.tag, "torcs-bin")


def tagged_processes(tag: str, comm: str | None = None) -> list[int]:
    """Live (not zombie) processes whose environment has ``FAULT_TAG=tag``."""
    want = f"FAULT_TAG={tag}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if comm is not None and (d / "comm").read_text().strip() != comm:
                continue
            stat = (d / "stat").read_text()
            if stat[stat.rindex(")") + 2:].split()[0] in ("Z", "X"):
                continue
            if want in (d / "environ").read_bytes().split(b"\0"):
                found.append(int(d.name))
        except (OSError, ValueError):
            continue
    return found


def wait_for(pred: Callable[[], Any], timeout: float = 120.0, what: str = "condition",
             poll: float = 0.05) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            value = pred()
        except Exception:  # noqa: BLE001 - e.g. the database is not there yet
            value = None
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def assert_no_torcs_left(lab: Lab, timeout: float = 15.0) -> None:
    """No torcs-bin started for this test is left (they die with their Python process)."""
    wait_for(lambda: not lab.torcs_bins(), timeout=timeout, what="no torcs-bin left")


def episodes(url: str, run_id: int = 1) -> Any:
    from torcs_lab import db

    engine = db.open_engine(url, create=False)
    try:
        return db.episodes_frame(engine, [run_id]).reset_index(drop=True)
    finally:
        engine.dispose()


def run_info(url: str, run_id: int = 1) -> Any:
    from torcs_lab import db

    engine = db.open_engine(url, create=False)
    try:
        return db.get_run(engine, run_id)
    finally:
        engine.dispose()


def episode_count(url: str, run_id: int = 1) -> int:
    from torcs_lab import db

    engine = db.open_engine(url, create=False)
    try:
        return db.episode_count(engine, run_id)
    finally:
        engine.dispose()


def best_checkpoint(url: str, run_id: int = 1) -> tuple[int, float]:
    """(episode, smoothed return) of the run's ``best`` checkpoint."""
    import json

    state = json.loads((run_info(url, run_id).checkpoint_dir / "best.state.json").read_text())
    return int(state["episode"]), float(state["best_smoothed_return"])


def keys(frame: Any) -> list[tuple[Any, ...]]:
    """Episodes as tuples of what must match bit for bit (NaN as None)."""
    rows = []
    for rec in frame[KEY_COLUMNS].itertuples(index=False):
        rows.append(tuple(None if isinstance(v, float) and v != v else v for v in rec))
    return rows


def assert_done_with_budget(url: str, run_id: int = 1, steps: int = STEPS) -> Any:
    """The run ended done with exactly its step budget, episode indices contiguous."""
    info = run_info(url, run_id)
    eps = episodes(url, run_id)
    assert info.status == "done", (info.status, info.error)
    assert info.steps_done == steps and int(eps["length"].sum()) == steps
    assert eps["index"].tolist() == list(range(len(eps)))
    assert (eps["global_step"] == eps["length"].cumsum().shift(fill_value=0)).all()
    return eps


def assert_kept(before: Any, after: Any, upto: int) -> None:
    """Episodes with index < ``upto`` recorded before the fault are unchanged: the same
    rows (same values, same creation time: not deleted and written again)."""
    b = before[before["index"] < upto]
    a = after[after["index"] < upto]
    assert len(b) == upto and keys(a) == keys(b)
    assert a["created"].tolist() == b["created"].tolist()


def one_line(text: str, *needles: str) -> str:
    """The one line of ``text`` that says what happened (contains every needle); also
    checks that no traceback is anywhere in ``text``."""
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if all(n in ln for n in needles)]
    assert len(lines) == 1, (needles, text)
    return lines[0]


def error_line(res: subprocess.CompletedProcess[str], *needles: str) -> str:
    """A failed command's output is exactly one line, ``error: ...`` on stderr."""
    assert res.returncode != 0, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def kill_mid_episode(lab: Lab, proc: subprocess.Popen[str], sig: signal.Signals,
                     after: int = 3) -> tuple[Any, str]:
    """Once ``after`` episodes are recorded, send ``sig`` a moment into the next episode
    and wait for the process to end: (the episodes recorded before the signal, its
    output). (After a SIGKILL nothing more can be recorded, so they are read then.)"""
    wait_for(lambda: episode_count(lab.url) >= after, what=f"{after} episodes")
    time.sleep(0.12)  # an episode of 100 steps takes about 0.3 s here
    before = None if sig == signal.SIGKILL else episodes(lab.url)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return (episodes(lab.url) if before is None else before), out + err


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
