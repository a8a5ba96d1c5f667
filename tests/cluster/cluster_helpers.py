"""Helpers of the cluster tests: processes found by the tests' tag, waiting, adding a
node, ``torcs-lab`` in a subprocess."""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

CLI = str(Path(sys.executable).with_name("torcs-lab"))
STANDIN = f"{Path(__file__).parents[1] / 'experiments' / 'standin_trainer.py'}:StandInTrainer"
TAG = secrets.token_hex(6)
SESSION_SERVERS = ("postgres",)  # tests/conftest.py's server: lives for the whole session


def tagged_processes(tag: str = TAG, comm: str | None = None) -> list[tuple[int, str]]:
    """Live processes (not this one, not zombies, not the session's PostgreSQL server)
    whose environment has the tag:
    ``[(pid, command name)]``."""
    want = f"CLUSTER_TAG={tag}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            name = (d / "comm").read_text().strip()
            if (comm is not None and name != comm) or name in SESSION_SERVERS:
                continue
            stat = (d / "stat").read_text()
            if stat[stat.rindex(")") + 2:].split()[0] in ("Z", "X"):
                continue
            if want in (d / "environ").read_bytes().split(b"\0"):
                found.append((int(d.name), name))
        except (OSError, ValueError):
            continue
    return found


def wait_for(pred: Callable[[], Any], timeout: float = 60.0, what: str = "condition",
             poll: float = 0.1) -> Any:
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


def assert_nothing_left(timeout: float = 30.0) -> None:
    """No process of Ray or TORCS (nor a driver) started for the tests is left."""
    wait_for(lambda: not tagged_processes(), timeout=timeout,
             what=f"no Ray or TORCS process left (left: {tagged_processes()})")


def add_worker(cluster: Any, cpus: int = 1) -> Any:
    """A node that takes runs: ``cpus`` CPUs and the ``torcs`` resource."""
    return cluster.add_node(num_cpus=cpus, resources={"torcs": 1},
                            node_ip_address="127.0.0.1")


class Cli:
    def __init__(self, root: Path, env: dict[str, str]):
        self.root, self.env = root, env

    def run(self, *args: str, timeout: float = 300, **env: str
            ) -> subprocess.CompletedProcess[str]:
        return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout,
                              cwd=self.root, env={**self.env, **env})

    def start(self, *args: str, **env: str) -> subprocess.Popen[str]:
        return subprocess.Popen([CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=self.root, env={**self.env, **env},
                                start_new_session=True)
