"""No torcs-bin outlives the Python process that launched it, however that one ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from torcs_helpers import alive

pytestmark = pytest.mark.torcs

HOLDER = """
import sys, time
from torcs_lab.torcs.env import TorcsEnv
env = TorcsEnv("g-track-1")
obs, _ = env.reset()
env.step([0.0, 0.5, 0.0])
print(env.race.process.proc.pid, flush=True)
time.sleep(120)
"""


def _start_holder() -> tuple[subprocess.Popen, int]:
    p = subprocess.Popen([sys.executable, "-c", HOLDER], stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.strip().isdigit(), f"env holder did not start: {line!r}"
    return p, int(line)


def _gone_within(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.02)
    return False


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_torcs_dies_with_its_python_process(sig: signal.Signals) -> None:
    holder, torcs_pid = _start_holder()
    try:
        assert alive(torcs_pid)
        os.kill(holder.pid, sig)
        holder.wait(timeout=10)
        assert _gone_within(torcs_pid, 5), f"torcs-bin {torcs_pid} survived {sig.name}"
    finally:
        if holder.poll() is None:
            holder.kill()
        if alive(torcs_pid):
            os.kill(torcs_pid, signal.SIGKILL)
