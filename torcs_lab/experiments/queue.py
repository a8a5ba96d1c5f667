"""The run queue in the results database: queue, claim, heartbeat, re-queue, finish.

All state lives in the ``runs`` table, so any number of workers on any number of
machines can share one database (SQLite on one machine, PostgreSQL across machines).

Claiming is atomic: ``UPDATE runs SET status='running', worker_id=:me ... WHERE id=:id
AND status='queued'`` and the claim holds only when the row count is 1. On SQLite the
transaction is BEGIN IMMEDIATE (engine hook), so claims are serialized; on PostgreSQL
the row lock makes a concurrent second UPDATE see ``status='running'`` and match nothing.

Dead workers. A worker id is ``host:pid:random:space`` (``space``: this machine's boot
and process namespace), so a run marked running by a worker of this machine whose
process is gone is recognised at once (``worker_state``), without waiting for its
heartbeat to go stale; runs of other machines go stale after ``stale_after_s``. Either
way the run is re-queued with ``resume`` set: it continues from its last good
checkpoint, and the episodes up to that checkpoint stay as they were.

Checkpoint folders. Each run has a random ``uid`` (``runs.uid``, migration 0004) and
its folder is ``runs/run<ID>-<UID12>`` (next to a SQLite file; for a shared database on
the machine of the worker training it), with a ``run.json`` saying whose it is. A
folder is only ever deleted by the run that owns it, so two databases in one folder
never touch each other's checkpoints.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

from sqlalchemy import Connection, Engine, and_, delete, select, update
from sqlalchemy.orm import Session

from torcs_lab.db.engine import sqlite_path
from torcs_lab.db.episodes import delete_episodes_from
from torcs_lab.db.errors import mask_url
from torcs_lab.db.models import Evaluation, Experiment, Run, new_run_uid, utcnow
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.paths import results_dir

DEFAULT_MAX_ATTEMPTS = 3
ENV_STALE_S = "TORCS_LAB_STALE_S"
DEFAULT_STALE_S = 120.0
OWNER_FILE = "run.json"  # torcs_lab.training.checkpoints.OWNER_FILE


def default_stale_s() -> float:
    """Seconds without a heartbeat after which a run of another machine counts as dead."""
    try:
        return float(os.environ.get(ENV_STALE_S, DEFAULT_STALE_S))
    except ValueError:
        return DEFAULT_STALE_S


def _is_local(engine: Engine) -> bool:
    """SQLite: every worker is on this machine, so run folders can be fixed at queue time."""
    return sqlite_path(engine.url) is not None


def runs_root(engine: Engine) -> Path:
    """Where run folders go: ``runs/`` next to a SQLite file, else ``results/runs``."""
    path = sqlite_path(engine.url)
    return (path.parent if path is not None else results_dir()).resolve() / "runs"


def run_folder_name(run_id: int, uid: str) -> str:
    """``run12-3f9a0c1d2e4b``: the run's name (for people) and its uid (unique)."""
    return f"run{run_id}-{uid[:12]}"


# --------------------------------------------------------------------------- workers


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


# --------------------------------------------------------------------------- queue


@dataclass
class QueueResult:
    queued: list[int] = field(default_factory=list)  # newly queued or re-queued
    waiting: list[int] = field(default_factory=list)  # already queued or running
    done: list[int] = field(default_factory=list)  # skipped: done with the same config
    revived: list[int] = field(default_factory=list)  # were running, worker dead: re-queued
    messages: list[str] = field(default_factory=list)  # one line each, for the user

    @property
    def todo(self) -> list[int]:
        return self.queued + self.waiting


def ensure_experiment(session: Session, name: str, description: str = "") -> Experiment:
    exp = session.scalar(select(Experiment).where(Experiment.name == name))
    if exp is None:
        exp = Experiment(name=name, description=description)
        session.add(exp)
        session.flush()
    elif description and exp.description != description:
        exp.description = description
    return exp


def _dead_values(worker: str | None, why: str) -> dict[str, object]:
    return {"status": "queued", "worker_id": None, "resume": True,
            "error": f"re-queued to resume from its last checkpoint: worker {worker} {why}"}


def queue_runs(
    engine: Engine,
    planned: list[PlannedRun],
    *,
    descriptions: dict[str, str] | None = None,
    resume: bool = False,
    stale_after_s: float | None = None,
) -> QueueResult:
    """Queue ``planned`` runs that are not done yet.

    A run is the same run when experiment, variant, seed and config hash match: done ->
    skipped; queued -> left alone (``resume`` is added, never taken away); running ->
    left alone while its worker lives, re-queued to resume when its worker is dead (its
    process gone from this machine, or no heartbeat for ``stale_after_s``);
    failed/cancelled -> queued again (from its checkpoint when ``resume``, else from
    scratch).
    """
    result = QueueResult()
    root = runs_root(engine)
    local = _is_local(engine)
    stale = default_stale_s() if stale_after_s is None else stale_after_s
    cutoff = utcnow() - timedelta(seconds=stale)
    with Session(engine, expire_on_commit=False) as s, s.begin():
        for p in planned:
            exp = ensure_experiment(s, p.experiment, (descriptions or {}).get(p.experiment, ""))
            h = p.config.config_hash()
            existing = s.scalars(
                select(Run)
                .where(
                    Run.experiment_id == exp.id,
                    Run.variant == p.variant,
                    Run.seed == p.seed,
                    Run.config_hash == h,
                )
                .order_by(Run.id)
            ).all()
            if any(r.status == "done" for r in existing):
                result.done.append(next(r.id for r in existing if r.status == "done"))
                continue
            live = [r for r in existing if r.status in ("queued", "running")]
            if live:
                for r in live:
                    if r.status == "queued" and resume:
                        r.resume = True
                    elif r.status == "running":
                        gone = worker_state(r.worker_id, r.started) == "dead"
                        silent = r.heartbeat is not None and r.heartbeat < cutoff
                        if gone or silent:
                            why = ("died (its process is gone)" if gone else
                                   f"sent no heartbeat for {stale:.0f} s")
                            for k, v in _dead_values(r.worker_id, why).items():
                                setattr(r, k, v)
                            result.revived.append(r.id)
                            result.messages.append(
                                f"run{r.id} was still marked running, but its worker "
                                f"{r.worker_id} {why}: re-queued to resume from its last "
                                "checkpoint")
                            continue
                if any(r.id in result.revived for r in live):
                    result.queued.append(live[0].id)
                else:
                    result.waiting.append(live[0].id)
                continue
            if existing:
                r = existing[-1]
                r.status = "queued"
                r.resume = resume
                r.cancel_requested = False
                r.error = None
                r.attempts = 0
                r.worker_id = None
                r.finished = None
                if r.uid is None:
                    r.uid = new_run_uid()
                if p.note:
                    r.note = p.note
                result.queued.append(r.id)
                continue
            r = Run(
                experiment_id=exp.id,
                variant=p.variant,
                seed=p.seed,
                status="queued",
                config=p.config.model_dump(mode="json"),
                config_hash=h,
                steps=p.config.steps,
                note=p.note,
                resume=resume,
                attempts=0,
                cancel_requested=False,
                steps_done=0,
                uid=new_run_uid(),
            )
            s.add(r)
            s.flush()
            if local:  # else the worker that claims it picks the folder (prepare_start)
                r.checkpoint_dir = str(root / run_folder_name(r.id, r.uid or ""))
            result.queued.append(r.id)
    return result


def claim_next(
    engine: Engine,
    worker_id: str,
    *,
    run_ids: list[int] | None = None,
    experiment: str | None = None,
    provenance: dict[str, object] | None = None,
) -> int | None:
    """Claim the oldest queued run (of ``run_ids`` / ``experiment`` if given); its id or None."""
    for _ in range(20):  # another worker may win a candidate: try the next one
        with engine.begin() as conn:
            q = select(Run.id).where(Run.status == "queued").order_by(Run.id).limit(1)
            if run_ids is not None:
                q = q.where(Run.id.in_(run_ids))
            if experiment is not None:
                q = q.join(Experiment, Run.experiment_id == Experiment.id).where(
                    Experiment.name == experiment
                )
            run_id = conn.scalar(q)
            if run_id is None:
                return None
            now = utcnow()
            res = conn.execute(
                update(Run)
                .where(Run.id == run_id, Run.status == "queued")
                .values(
                    status="running",
                    worker_id=worker_id,
                    started=now,
                    heartbeat=now,
                    attempts=Run.attempts + 1,
                    error=None,
                    finished=None,
                    **(provenance or {}),
                )
            )
            if res.rowcount == 1:
                return int(run_id)
    return None


def _update_owned(conn: Connection, run_id: int, worker_id: str, values: dict[str, object]) -> bool:
    """Update a run only while ``worker_id`` holds it and it is running; True if it did."""
    res = conn.execute(
        update(Run)
        .where(Run.id == run_id, Run.worker_id == worker_id, Run.status == "running")
        .values(**values)
    )
    return res.rowcount == 1


def still_owned(session: Session, run_id: int, worker_id: str,
                steps_done: int | None = None) -> bool:
    """In the caller's transaction: beat the heartbeat of a run we hold and say whether we
    still hold it (so what the caller writes next is only written while it does)."""
    values: dict[str, object] = {"heartbeat": utcnow()}
    if steps_done is not None:
        values["steps_done"] = steps_done
    res = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.worker_id == worker_id, Run.status == "running")
        .values(**values)
    )
    return res.rowcount == 1  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Beat:
    owned: bool  # the run is still ours and running (False: re-queued or finished elsewhere)
    cancel: bool  # `torcs-lab cancel` asked the run to stop


def heartbeat(engine: Engine, run_id: int, worker_id: str, steps_done: int | None = None) -> Beat:
    """Beat the heartbeat of a run we hold; tells whether we still hold it and if it was
    cancelled."""
    values: dict[str, object] = {"heartbeat": utcnow()}
    if steps_done is not None:
        values["steps_done"] = steps_done
    with engine.begin() as conn:
        if not _update_owned(conn, run_id, worker_id, values):
            return Beat(owned=False, cancel=True)
        cancel = conn.scalar(select(Run.cancel_requested).where(Run.id == run_id))
        return Beat(owned=True, cancel=bool(cancel))


def requeue_stale(
    engine: Engine, stale_after_s: float, max_attempts: int = DEFAULT_MAX_ATTEMPTS
) -> list[tuple[int, str]]:
    """Runs marked running whose worker died: its process is gone from this machine, or
    its heartbeat is older than ``stale_after_s``. Re-queued to resume from their last
    checkpoint, or failed once they have used ``max_attempts`` claims.
    Returns ``[(run_id, new_status), ...]``."""
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    changed: list[tuple[int, str]] = []
    with engine.begin() as conn:
        rows = conn.execute(
            select(Run.id, Run.attempts, Run.worker_id, Run.started, Run.heartbeat).where(
                Run.status == "running"
            )
        ).all()
        for run_id, attempts, worker, started, beat in rows:
            gone = worker_state(worker, started) == "dead"
            if not gone and not (beat is not None and beat < cutoff):
                continue
            why = ("died (its process is gone)" if gone
                   else "stopped sending heartbeats")
            if attempts >= max_attempts:
                vals: dict[str, object] = {
                    "status": "failed",
                    "finished": utcnow(),
                    "error": f"worker {worker} {why}; gave up after {attempts} attempts "
                    "(its checkpoint and episodes are kept: `--resume` continues it)",
                }
            else:
                vals = _dead_values(worker, why)
            res = conn.execute(
                update(Run)
                .where(Run.id == run_id, Run.status == "running", Run.worker_id == worker)
                .values(**vals)
            )
            if res.rowcount == 1:
                changed.append((int(run_id), str(vals["status"])))
    return changed


def finish_run(
    engine: Engine,
    run_id: int,
    worker_id: str,
    status: str,
    error: str | None = None,
    steps_done: int | None = None,
) -> bool:
    """Set the final status of a run we hold; False if it is no longer ours."""
    values: dict[str, object] = {
        "status": status,
        "finished": utcnow(),
        "error": error,
        "heartbeat": utcnow(),
    }
    if steps_done is not None:
        values["steps_done"] = steps_done
    with engine.begin() as conn:
        return _update_owned(conn, run_id, worker_id, values)


class CheckpointFolderError(RuntimeError):
    """A run's checkpoint folder holds another run's files (never deleted)."""


def _owner(path: Path) -> dict[str, object] | None:
    try:
        data = json.loads((path / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _write_owner(path: Path, run_id: int, uid: str, engine: Engine) -> None:
    if (path / OWNER_FILE).is_file():
        return
    data = {"run": f"run{run_id}", "run_uid": uid, "database": mask_url(engine.url),
            "created": utcnow().isoformat(timespec="seconds")}
    tmp = path / f".{OWNER_FILE}.tmp"
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path / OWNER_FILE)


def prepare_start(engine: Engine, run_id: int, resume: bool) -> Path:
    """Before training: the run's checkpoint folder, made and marked as the run's. When not
    resuming (a restart from scratch) drop what an earlier attempt left: its episodes,
    periodic evaluations and checkpoints, but only in a folder that is this run's own
    (a legacy ``runs/run<ID>`` folder may be another database's: it is left alone and the
    run moves to its own folder)."""
    with engine.begin() as conn:
        cdir, uid = conn.execute(
            select(Run.checkpoint_dir, Run.uid).where(Run.id == run_id)).one()
        if not uid:
            uid = new_run_uid()
            conn.execute(update(Run).where(Run.id == run_id).values(uid=uid))
        own = runs_root(engine) / run_folder_name(run_id, uid)
        if not cdir:
            cdir = str(own)
        elif not resume:
            cdir = str(own)  # from scratch: always in its own folder
        elif not _is_local(engine) and not Path(cdir).is_dir():
            cdir = str(own)  # its checkpoints are on another machine: none here
        conn.execute(update(Run).where(Run.id == run_id).values(checkpoint_dir=cdir))
        if not resume:
            with Session(bind=conn) as s:
                delete_episodes_from(s, run_id, 0)
                s.execute(delete(Evaluation).where(Evaluation.run_id == run_id,
                                                   Evaluation.step.is_not(None)))
                s.flush()
    path = Path(cdir)
    mine = path.name == run_folder_name(run_id, uid)
    owner = _owner(path) if path.is_dir() else None
    if owner is not None and owner.get("run_uid") not in (None, uid):
        raise CheckpointFolderError(
            f"checkpoint folder {path} belongs to another run ({owner.get('run')} of "
            f"{owner.get('database')}): not touching it")
    if not resume and path.exists():
        if not mine:  # never happens (from scratch means its own folder); be safe anyway
            raise CheckpointFolderError(f"not deleting {path}: it is not run{run_id}'s folder")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    if mine:
        _write_owner(path, run_id, uid, engine)
    return path


def run_uid(engine: Engine, run_id: int) -> str | None:
    """The run's ``runs.uid`` (None for a run that has none yet)."""
    with engine.connect() as conn:
        return conn.scalar(select(Run.uid).where(Run.id == run_id))


def cancel_run(engine: Engine, run_id: int) -> str:
    """Cancel a run: a queued one at once; a running one is asked to stop (its worker
    notices at the next heartbeat). Returns what happened, for the CLI."""
    with engine.begin() as conn:
        status = conn.scalar(select(Run.status).where(Run.id == run_id))
        if status is None:
            raise LookupError(f"no run run{run_id} in the database")
        if status == "queued":
            conn.execute(
                update(Run)
                .where(and_(Run.id == run_id, Run.status == "queued"))
                .values(status="cancelled", finished=utcnow())
            )
            return "cancelled"
        if status == "running":
            conn.execute(update(Run).where(Run.id == run_id).values(cancel_requested=True))
            return "cancel requested"
        return f"already {status}"


# --------------------------------------------------------------------------- input checks


class RunRequestError(ValueError):
    """Bad input to `run`/`queue`/`worker`, found before anything is queued."""


def check_run_request(*, workers: int | None = None, seeds: list[int] | None = None,
                      steps: int | None = None, device: str | None = None,
                      db_url: str | None = None, max_attempts: int | None = None,
                      stale_after_s: float | None = None) -> None:
    """Validate what a command was given before it queues or trains anything; raises
    ``RunRequestError`` (or the database's ``DatabaseUrlError``) with one line."""
    if workers is not None and workers < 1:
        raise RunRequestError(f"--workers {workers}: need at least 1 worker process")
    if seeds is not None:
        if not seeds:
            raise RunRequestError("--seeds: give at least one seed")
        bad = [s for s in seeds if s < 0]
        if bad:
            raise RunRequestError(f"--seeds: seeds are non-negative integers, got {bad[0]}")
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            raise RunRequestError(f"--seeds: seed {dup[0]} is given twice")
    if steps is not None and steps <= 0:
        raise RunRequestError(f"--steps {steps}: must be a positive number of control steps")
    if device is not None:
        if device not in ("cpu", "cuda", "auto") and not device.startswith("cuda:"):
            raise RunRequestError(f"--device {device!r}: allowed: cpu, cuda, auto")
        if device.startswith("cuda"):
            from torcs_lab.agent.ddpg import resolve_device  # imports torch: only for cuda

            try:
                resolve_device(device)
            except ValueError as e:
                raise RunRequestError(f"--device {device}: {e}") from None
    if max_attempts is not None and max_attempts < 1:
        raise RunRequestError(f"--max-attempts {max_attempts}: must be at least 1")
    if stale_after_s is not None and not stale_after_s > 0:
        raise RunRequestError(f"--stale-after {stale_after_s}: must be a positive number of "
                              "seconds")
    from torcs_lab.db.engine import check_db_url

    check_db_url(db_url)
