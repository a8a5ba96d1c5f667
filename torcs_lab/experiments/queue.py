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

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import timedelta

from sqlalchemy import Connection, Engine, and_, select, update
from sqlalchemy.orm import Session

from torcs_lab.db.models import Experiment, Run, new_run_uid
from torcs_lab.db.runinfo import utcnow
from torcs_lab.experiments.folders import is_local, run_folder_name, runs_root
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.experiments.workers import default_stale_s, worker_state

DEFAULT_MAX_ATTEMPTS = 3



# --------------------------------------------------------------------------- workers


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


def _lost_attempt(nodes: list[dict[str, object]] | None, worker: str | None
                  ) -> list[dict[str, object]] | None:
    """``runs.nodes`` with the open entry of ``worker``'s attempt closed as ``lost`` (None:
    nothing to change)."""
    if not nodes or nodes[-1].get("worker") != worker or nodes[-1].get("status") is not None:
        return None
    out = [dict(n) for n in nodes]
    out[-1].update(ended=utcnow().isoformat(timespec="seconds"), status="lost")
    return out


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
    local = is_local(engine)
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
                            closed = _lost_attempt(r.nodes, r.worker_id)
                            for k, v in _dead_values(r.worker_id, why).items():
                                setattr(r, k, v)
                            if closed is not None:
                                r.nodes = closed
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
    attempt: dict[str, object] | None = None,
) -> int | None:
    """Claim the oldest queued run (of ``run_ids`` / ``experiment`` if given); its id or None.
    ``attempt``: where this attempt runs (node, address, ...), appended to ``runs.nodes``
    in the claim's transaction, with the attempt number, the worker and the time."""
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
                if attempt is not None:
                    _append_attempt(conn, int(run_id), worker_id, now, attempt)
                return int(run_id)
    return None


def _append_attempt(conn: Connection, run_id: int, worker_id: str, now: object,
                    attempt: dict[str, object]) -> None:
    row = conn.execute(select(Run.attempts, Run.nodes).where(Run.id == run_id)).one()
    entry = {"attempt": int(row.attempts), **attempt, "worker": worker_id,
             "started": now.isoformat(timespec="seconds"),  # type: ignore[attr-defined]
             "ended": None, "status": None}
    conn.execute(update(Run).where(Run.id == run_id)
                 .values(nodes=[*(row.nodes or []), entry]))


def end_attempt(engine: Engine, run_id: int, worker_id: str, status: str) -> None:
    """Fill in ``ended`` and ``status`` of the ``runs.nodes`` entry of ``worker_id``'s
    attempt (the outcome of that attempt: done, failed, cancelled, lost, ...)."""
    with engine.begin() as conn:
        nodes = conn.scalar(select(Run.nodes).where(Run.id == run_id))
        if not nodes:
            return
        nodes = [dict(n) for n in nodes]
        for n in reversed(nodes):
            if n.get("worker") == worker_id:
                n["ended"] = utcnow().isoformat(timespec="seconds")
                n["status"] = status
                break
        else:
            return
        conn.execute(update(Run).where(Run.id == run_id).values(nodes=nodes))


def take_over_dead_attempt(engine: Engine, run_id: int, marker: str, why: str) -> bool:
    """A run still marked running by an earlier attempt whose worker id contains
    ``marker`` (the same job: Ray starts an attempt again only once the last one is dead)
    is re-queued to resume from its last checkpoint. True if it was."""
    return _close_dead_attempt(engine, run_id, marker,
                               lambda worker_id: _dead_values(worker_id, why))


def end_dead_attempt(engine: Engine, run_id: int, marker: str, status: str,
                     error: str) -> bool:
    """Give ``status`` (failed, cancelled) to a run still marked running by an attempt
    whose worker id contains ``marker`` and that is dead and will not be tried again (its
    retries are used up, or it was killed)."""
    return _close_dead_attempt(
        engine, run_id, marker,
        lambda _worker_id: {"status": status, "finished": utcnow(), "error": error})


def _close_dead_attempt(engine: Engine, run_id: int, marker: str,
                        values_for: Callable[[str | None], dict[str, object]]) -> bool:
    """Set ``values_for(worker_id)`` on a run still marked running by the dead attempt
    whose worker id contains ``marker``, closing that attempt in ``runs.nodes``; only if
    no one else changed the run meanwhile. True if it was set."""
    with engine.begin() as conn:
        row = conn.execute(select(Run.status, Run.worker_id, Run.nodes)
                           .where(Run.id == run_id)).one_or_none()
        if row is None or row.status != "running" or marker not in (row.worker_id or ""):
            return False
        values = values_for(row.worker_id)
        closed = _lost_attempt(row.nodes, row.worker_id)
        if closed is not None:
            values["nodes"] = closed
        res = conn.execute(update(Run).where(Run.id == run_id, Run.status == "running",
                                             Run.worker_id == row.worker_id).values(**values))
        return res.rowcount == 1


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
            select(Run.id, Run.attempts, Run.worker_id, Run.started, Run.heartbeat,
                   Run.nodes).where(Run.status == "running")
        ).all()
        for run_id, attempts, worker, started, beat, nodes in rows:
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
            closed = _lost_attempt(nodes, worker)
            if closed is not None:
                vals["nodes"] = closed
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


