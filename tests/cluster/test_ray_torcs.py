"""A real short TORCS run on the Ray executor, the way a user starts it: `torcs-lab run
EXP --executor ray` with no address starts a local Ray for the command. Meanwhile no
socket of its processes (Ray's, the task's, torcs-bin) listens anywhere but 127.0.0.1;
afterwards none of them is left."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from cluster_helpers import TAG, assert_nothing_left, tagged_processes
from sqlalchemy import select

from torcs_lab import db
from torcs_lab.db.models import Run

pytestmark = [pytest.mark.cluster, pytest.mark.torcs]

STEPS = 600
TOML = f"""
[defaults]
steps = {STEPS}
seeds = [0]
tracks = ["g-track-1"]
eval_tracks = ["g-track-1"]
checkpoint_every = 2
episode = {{ kind = "constant", max_steps = 100 }}
agent = {{ warmup_steps = 50, buffer_size = 5000 }}

[experiments.tiny]
description = "a tiny real run on Ray"
"""
_PID = re.compile(r"pid=(\d+)")


def listening(pids: set[int]) -> list[tuple[str, str, int]]:
    """(protocol, local address, pid) of every TCP/UDP socket of ``pids`` that listens."""
    out = []
    for proto, flag in (("tcp", "-tlnpH"), ("udp", "-ulnpH")):
        text = subprocess.run(["ss", flag], capture_output=True, text=True, check=True).stdout
        for line in text.splitlines():
            cols = line.split()
            if len(cols) < 5:
                continue
            for pid in map(int, _PID.findall(line)):
                if pid in pids:
                    out.append((proto, cols[3], pid))
    return out


def _loopback(address: str) -> bool:
    host = address.rsplit(":", 1)[0].strip("[]").removeprefix("::ffff:")  # gRPC's IPv4
    return host.startswith("127.") or host == "::1"  # as an IPv4-mapped IPv6 address


@pytest.fixture(scope="module")
def torcs_ready() -> None:
    from torcs_lab.torcs import install
    from torcs_lab.torcs.errors import TorcsNotInstalled

    try:
        install.ensure_overlay()
    except TorcsNotInstalled as e:
        pytest.skip(f"needs TORCS and the robot: {e}")


def test_a_real_torcs_run_on_a_local_ray_binds_only_loopback(cli, torcs_ready: None,
                                                              tmp_path: Path) -> None:
    (tmp_path / "experiments.toml").write_text(TOML)
    url = f"sqlite:///{tmp_path / 'results' / 'torcs-lab.db'}"
    p = cli.start("run", "tiny", "--executor", "ray", "--db", url)
    seen: dict[tuple[str, str, int], str] = {}
    names: dict[int, str] = {}
    while p.poll() is None:
        procs = dict(tagged_processes(TAG))
        names.update(procs)
        for sock in listening(set(procs)):
            seen.setdefault(sock, procs.get(sock[2], "?"))
    out, errtext = p.communicate(timeout=30)
    assert p.returncode == 0, out + errtext
    assert "started a local Ray on 127.0.0.1" in out
    engine = db.open_engine(url, create=False)
    info = db.get_run(engine, 1)
    assert info.status == "done" and info.steps_done == STEPS
    with engine.connect() as conn:
        entry = conn.scalar(select(Run.nodes).where(Run.id == 1))[-1]
    assert entry["executor"] == "ray" and entry["status"] == "done"
    assert db.episode_count(engine, 1) == STEPS // 100
    engine.dispose()
    # the check saw Ray's servers, and every socket it saw was on loopback
    assert {"gcs_server", "raylet"} <= {seen[s] for s in seen}, seen
    outside = [(s, seen[s]) for s in seen if not _loopback(s[1])]
    assert outside == [], f"listening outside 127.0.0.1: {outside}"
    assert_nothing_left()
