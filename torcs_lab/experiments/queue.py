"""The run queue in the results database: queue, claim, heartbeat, re-queue, finish.

All state lives in the ``runs`` table, so any number of workers on any number of
machines can share one database (SQLite on one machine, PostgreSQL across machines).

Claiming is atomic: ``UPDATE runs SET status='running', worker_id=:me ... WHERE id=:id
AND status='queued'`` and the claim holds only when the row count is 1. On SQLite the
transaction is BEGIN IMMEDIATE (engine hook), so claims are serialized; on PostgreSQL
the row lock makes a concurrent second UPDATE see ``status='running'`` and match nothing.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path

from sqlalchemy import Connection, Engine, and_, delete, select, update
from sqlalchemy.orm import Session

from torcs_lab.db.engine import sqlite_path
from torcs_lab.db.models import Episode, Experiment, Run, utcnow
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.paths import results_dir

DEFAULT_MAX_ATTEMPTS = 3


def _is_local(engine: Engine) -> bool:
    """SQLite: every worker is on this machine, so run folders can be fixed at queue time."""
    return sqlite_path(engine.url.render_as_string(hide_password=False)) is not None


def runs_root(engine: Engine) -> Path:
    """Where run folders go: ``runs/`` next to a SQLite file, else ``results/runs``."""
    path = sqlite_path(engine.url.render_as_string(hide_password=False))
    return (path.parent if path is not None else results_dir()).resolve() / "runs"


@dataclass
class QueueResult:
    queued: list[int] = field(default_factory=list)  # newly queued or re-queued
    waiting: list[int] = field(default_factory=list)  # already queued or running
    done: list[int] = field(default_factory=list)  # skipped: done with the same config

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


def queue_runs(
    engine: Engine,
    planned: list[PlannedRun],
    *,
    descriptions: dict[str, str] | None = None,
    resume: bool = False,
) -> QueueResult:
    """Queue ``planned`` runs that are not done yet.

    A run is the same run when experiment, variant, seed and config hash match: done ->
    skipped; queued/running -> left alone (``resume`` is recorded on queued ones);
    failed/cancelled -> queued again (from its checkpoint when ``resume``).
    """
    result = QueueResult()
    root = runs_root(engine)
    local = _is_local(engine)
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
                    if r.status == "queued":
                        r.resume = resume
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
            )
            s.add(r)
            s.flush()
            if local:  # else the worker that claims it picks the folder (prepare_start)
                r.checkpoint_dir = str(root / f"run{r.id}")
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
    """Runs marked running whose heartbeat is older than ``stale_after_s``: their worker
    died. Re-queued, or failed once they have used ``max_attempts`` claims.
    Returns ``[(run_id, new_status), ...]``."""
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    changed: list[tuple[int, str]] = []
    with engine.begin() as conn:
        rows = conn.execute(
            select(Run.id, Run.attempts, Run.worker_id).where(
                Run.status == "running", Run.heartbeat < cutoff
            )
        ).all()
        for run_id, attempts, worker in rows:
            if attempts >= max_attempts:
                vals = {
                    "status": "failed",
                    "finished": utcnow(),
                    "error": f"worker {worker} stopped sending heartbeats; gave up after "
                    f"{attempts} attempts",
                }
            else:
                vals = {
                    "status": "queued",
                    "worker_id": None,
                    "error": f"re-queued: worker {worker} stopped sending heartbeats",
                }
            res = conn.execute(
                update(Run)
                .where(Run.id == run_id, Run.status == "running", Run.heartbeat < cutoff)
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


def prepare_start(engine: Engine, run_id: int, resume: bool) -> Path:
    """Before training: make the checkpoint folder; when not resuming, a restart from
    scratch, drop what an earlier attempt left (episodes, checkpoints)."""
    with engine.begin() as conn:
        cdir = conn.scalar(select(Run.checkpoint_dir).where(Run.id == run_id))
        if not cdir or (not resume and not _is_local(engine)):
            # A shared database: the folder is on the machine of the worker training it.
            cdir = str(runs_root(engine) / f"run{run_id}")
            conn.execute(update(Run).where(Run.id == run_id).values(checkpoint_dir=cdir))
        if not resume:
            conn.execute(delete(Episode).where(Episode.run_id == run_id))
    path = Path(cdir)
    if not resume and path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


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
