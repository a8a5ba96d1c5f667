"""Who trains a run, and whether that worker is still alive.

A worker id is ``host:pid:random:space`` (``space``: this machine's boot and process
namespace), so a run marked running by a worker of this machine whose process is gone is
recognised at once (``worker_state``), without waiting for its heartbeat to go stale;
runs of other machines go stale after the heartbeat timeout (``queue.requeue_stale``).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import socket
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from torcs_lab.db.runinfo import utcnow

ENV_STALE_S = "TORCS_LAB_STALE_S"
DEFAULT_STALE_S = 120.0


def default_stale_s() -> float:
    """Seconds without a heartbeat after which a run of another machine counts as dead."""
    try:
        return float(os.environ.get(ENV_STALE_S, DEFAULT_STALE_S))
    except ValueError:
        return DEFAULT_STALE_S


@dataclass(frozen=True)
class WorkerRef:
    host: str
    pid: int
    space: str  # "" for ids written before this format


def process_space() -> str:
    """Which process-id space this process lives in: boot id + pid namespace, hashed.
    Two processes with the same space see each other's pids."""
    parts = []
    for path in ("/proc/sys/kernel/random/boot_id",):
        with contextlib.suppress(OSError):
            parts.append(Path(path).read_text().strip())
    with contextlib.suppress(OSError):
        parts.append(os.readlink("/proc/self/ns/pid"))
    parts.append(socket.gethostname())
    return hashlib.sha1("|".join(parts).encode()).hexdigest()[:8]


def new_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}:{process_space()}"


def parse_worker_id(worker_id: str | None) -> WorkerRef | None:
    if not worker_id:
        return None
    parts = worker_id.rsplit(":", 3)
    if len(parts) == 4 and parts[1].isdigit():
        return WorkerRef(parts[0], int(parts[1]), parts[3])
    parts = worker_id.rsplit(":", 2)  # host:pid:random (before the space was added)
    if len(parts) == 3 and parts[1].isdigit():
        return WorkerRef(parts[0], int(parts[1]), "")
    return None


def _proc_start_epoch(pid: int) -> float | None:
    """When process ``pid`` started (seconds since the epoch); None if unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat[stat.rindex(")") + 2:].split()[19])
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text()
                     .splitlines() if line.startswith("btime "))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, StopIteration, IndexError):
        return None


def _proc_is_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2:].split()[0] in ("Z", "X")
    except (OSError, ValueError, IndexError):
        return False


def worker_state(worker_id: str | None, started: datetime | None = None) -> str:
    """``alive`` / ``dead`` for a worker of this machine (its process is there or gone,
    or its pid now belongs to a process started after the run was claimed); ``unknown``
    for a worker of another machine (only its heartbeat can tell)."""
    ref = parse_worker_id(worker_id)
    if ref is None or ref.host != socket.gethostname():
        return "unknown"
    if ref.space and ref.space != process_space():
        return "unknown"  # same host name, but another machine or container
    if ref.pid == os.getpid():
        return "alive"
    try:
        os.kill(ref.pid, 0)
    except ProcessLookupError:
        return "dead"
    except PermissionError:
        pass  # exists, someone else's
    except OSError:
        return "unknown"
    if _proc_is_zombie(ref.pid):
        return "dead"
    if started is not None:
        began = _proc_start_epoch(ref.pid)
        claimed = started.replace(tzinfo=UTC).timestamp()
        if began is not None and began > claimed + 2.0:
            return "dead"  # the pid was reused by a newer process
    return "alive"


def display_status(status: str, worker_id: str | None, started: datetime | None,
                   heartbeat: datetime | None, stale_after_s: float | None = None) -> str:
    """The status to show: ``stale`` for a run still marked running whose worker is gone
    (its process, on this machine) or silent for ``stale_after_s`` (any machine)."""
    if status != "running":
        return status
    if worker_state(worker_id, started) == "dead":
        return "stale"
    limit = default_stale_s() if stale_after_s is None else stale_after_s
    if heartbeat is not None and utcnow() - heartbeat > timedelta(seconds=limit):
        return "stale"
    return status
