"""Workers: claim runs from the queue, train them, record every episode.

``run_worker`` is one worker (one simulator, one run at a time) and drains the queue;
``run_runs`` executes a set of queued runs with K worker processes and shows their
progress. The trainer is ``torcs_lab.training.trainer.DDPGTrainer`` (imported lazily)
unless ``trainer_spec`` / ``$TORCS_LAB_TRAINER`` names another class as
``package.module:Class`` or ``/path/to/file.py:Class`` (tests use a stand-in trainer).

Resume rule (see ``RunContext.resumed`` in torcs_lab/common/records.py): with
``ctx.resume`` the trainer loads its checkpoint and reports the checkpoint's next
episode index; episodes stored from that index on are deleted, so the database matches
the checkpoint. ``record_episode`` applies the same rule to each episode it stores. A
run re-queued because its worker died (``queue.requeue_stale``, ``queue.queue_runs``)
always resumes.

Ownership: ``DbRunContext.record_episode`` writes an episode in the same transaction
that checks the worker still holds the run, so a worker whose run was re-queued and
taken over never writes into it again (nor checkpoints into its folder).

Signals: the first SIGINT/SIGTERM asks the current run to stop (``ctx.should_stop()``);
the trainer forgets the episode in flight, checkpoints the start of that episode and
returns; the run is marked ``cancelled`` and every episode already recorded stays, so
``--resume`` continues exactly as if never stopped. A second signal interrupts at once
(still marked cancelled; the resume then starts from the last regular checkpoint).

Warnings for the user (a damaged checkpoint fallen back from, a simulator failure)
come through ``DbRunContext.warn`` as ``{"type": "warning"}`` events, one line each.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import platform
import signal
import socket
import subprocess
import threading
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import Trainer
from torcs_lab.db.engine import open_engine
from torcs_lab.db.models import Run
from torcs_lab.experiments.context import DbRunContext, Sink, StopFlag
from torcs_lab.experiments.queue import (
    DEFAULT_MAX_ATTEMPTS,
    claim_next,
    end_attempt,
    finish_run,
    requeue_stale,
)
from torcs_lab.experiments.storage import (
    MirroredRunContext,
    Storage,
    prepare_run_storage,
)
from torcs_lab.experiments.workers import default_stale_s, new_worker_id
from torcs_lab.paths import REPO_ROOT
from torcs_lab.training.checkpoints import CheckpointError
from torcs_lab.training.cores import ENV_RUNS_AT_ONCE, environment

ENV_TRAINER = "TORCS_LAB_TRAINER"
ENV_HEARTBEAT_S = "TORCS_LAB_HEARTBEAT_S"
DEFAULT_HEARTBEAT_S = 10.0



def _env_float(name: str, default: float) -> float:
    try:
        return float(os.environ.get(name, default))
    except ValueError:
        return default


def default_heartbeat_s() -> float:
    return _env_float(ENV_HEARTBEAT_S, DEFAULT_HEARTBEAT_S)


# --------------------------------------------------------------------------- trainer


def load_trainer_class(spec: str | None = None) -> type:
    """The trainer class named by ``spec`` (or ``$TORCS_LAB_TRAINER``), else DDPGTrainer."""
    spec = spec or os.environ.get(ENV_TRAINER)
    if not spec:
        from torcs_lab.training.trainer import DDPGTrainer  # lazy: pulls in torch and TORCS

        return DDPGTrainer
    mod_name, sep, cls_name = spec.rpartition(":")
    if not sep or not mod_name or not cls_name:
        raise ValueError(f"bad trainer {spec!r}: expected package.module:Class or file.py:Class")
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        mspec = importlib.util.spec_from_file_location(f"_torcs_lab_trainer_{path.stem}", path)
        if mspec is None or mspec.loader is None:
            raise ValueError(f"cannot load trainer file {path}")
        module = importlib.util.module_from_spec(mspec)
        mspec.loader.exec_module(module)
    else:
        module = importlib.import_module(mod_name)
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise ValueError(f"trainer module {mod_name!r} has no class {cls_name!r}") from None


def make_trainer(config: RunConfig, spec: str | None, device: str | None) -> Trainer:
    cls = load_trainer_class(spec)
    return cls(device=device or config.device, show_progress=False)


# --------------------------------------------------------------------------- provenance


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def provenance() -> dict[str, object]:
    """Where and with what a run is trained: host, git commit and dirty flag, versions."""
    from importlib.metadata import PackageNotFoundError, version

    versions: dict[str, str] = {"python": platform.python_version()}
    for pkg in ("torcs-lab", "torch", "numpy", "gymnasium", "sqlalchemy", "pydantic"):
        with contextlib.suppress(PackageNotFoundError):
            versions[pkg] = version(pkg)
    status = _git("status", "--porcelain")
    return {
        "host": socket.gethostname(),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "package_versions": versions,
    }


# --------------------------------------------------------------------------- context


# --------------------------------------------------------------------------- worker


@dataclass
class WorkerSummary:
    worker_id: str
    finished: dict[int, str] = field(default_factory=dict)  # run id -> final status
    interrupted: bool = False


@contextlib.contextmanager
def _signals(stop: StopFlag) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        stop.signals += 1
        stop.set()
        if stop.signals > 1:
            raise KeyboardInterrupt

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def execute_run(
    engine: Engine,
    run_id: int,
    worker_id: str,
    *,
    trainer_spec: str | None,
    device: str | None,
    stop: StopFlag,
    sink: Sink | None,
    heartbeat_s: float,
    storage: Storage | None = None,
    context_class: type[MirroredRunContext] | None = None,
    attempt_log: bool = False,
) -> str:
    """Train one claimed run to its final status (done / failed / cancelled).
    ``storage``: where a run starting from scratch keeps its checkpoints (``--storage``;
    default: the folder next to the database). ``context_class``: a ``RunContext`` that
    does more (Ray Tune's trials report their metrics through it). ``attempt_log``: fill
    in the outcome of this attempt in ``runs.nodes``."""
    with engine.connect() as conn:
        row = conn.execute(select(Run.config, Run.resume).where(Run.id == run_id)).one()
    config = RunConfig.model_validate(row.config)
    resume = bool(row.resume)
    status, error = "done", None
    try:
        prepared = prepare_run_storage(engine, run_id, resume, storage or Storage(), worker_id)
    except Exception as e:  # noqa: BLE001 - e.g. a folder that is another run's
        status, error = "failed", f"{type(e).__name__}: {e}"
        finish_run(engine, run_id, worker_id, status, error)
        if attempt_log:
            end_attempt(engine, run_id, worker_id, status)
        if sink:
            sink({"type": "end", "run": run_id, "status": status, "error": error})
        return status
    with engine.connect() as conn:
        uid = conn.scalar(select(Run.uid).where(Run.id == run_id)) or ""
    cls = context_class or (MirroredRunContext if prepared.remote else DbRunContext)
    ctx = cls(engine, run_id, worker_id, prepared.checkpoint_dir, resume, stop, sink,
              heartbeat_s, run_uid=uid)
    if isinstance(ctx, MirroredRunContext):
        ctx.remote = prepared.remote
    if sink:
        sink({"type": "start", "run": run_id, "total": config.steps, "resume": resume})
    ctx.start()
    try:
        trainer = make_trainer(config, trainer_spec, device)
        trainer.train(config, ctx)
        if ctx.should_stop() and ctx.steps_done < config.steps:
            status = "cancelled"
    except KeyboardInterrupt:
        status, error = "cancelled", "interrupted"
        stop.set()
    except Exception as e:  # the trainer's failure is the run's failure, not the worker's
        status = "failed"
        if isinstance(e, CheckpointError):  # says all in one line: no traceback
            error = str(e)
        else:
            error = f"{type(e).__name__}: {e}\n\n{traceback.format_exc()}"[-8000:]
    finally:
        ctx.close()
    if ctx.lost:
        status = "lost"  # someone else holds it now: leave the row alone
    elif not finish_run(engine, run_id, worker_id, status, error, ctx.steps_done):
        status = "lost"
    if attempt_log:
        end_attempt(engine, run_id, worker_id, status)
    if sink:
        sink({"type": "end", "run": run_id, "status": status, "error": error})
    return status


def run_worker(
    db_url: str | None = None,
    *,
    run_ids: list[int] | None = None,
    experiment: str | None = None,
    trainer_spec: str | None = None,
    device: str | None = None,
    wait: bool = False,
    poll_s: float = 5.0,
    heartbeat_s: float | None = None,
    stale_after_s: float | None = None,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    max_runs: int | None = None,
    sink: Sink | None = None,
    stop: StopFlag | None = None,
    worker_id: str | None = None,
    storage: Storage | None = None,
) -> WorkerSummary:
    """Drain the queue: claim, train and finish runs until none is left (or, with ``wait``,
    until stopped). ``run_ids``/``experiment`` restrict what is claimed. Stale runs (a dead
    worker's) are re-queued before each claim."""
    engine = open_engine(db_url)
    heartbeat_s = heartbeat_s or default_heartbeat_s()
    stale_after_s = stale_after_s or default_stale_s()
    stop = stop or StopFlag()
    summary = WorkerSummary(worker_id or new_worker_id())
    prov = provenance()
    with _signals(stop):
        try:
            while not stop.is_set():
                if max_runs is not None and len(summary.finished) >= max_runs:
                    break
                for rid, st in requeue_stale(engine, stale_after_s, max_attempts):
                    if sink:
                        sink({"type": "stale", "run": rid, "status": st})
                rid = claim_next(
                    engine,
                    summary.worker_id,
                    run_ids=run_ids,
                    experiment=experiment,
                    provenance=prov,
                )
                if rid is None:
                    if not wait:
                        break
                    if sink:
                        sink({"type": "idle"})
                    stop.wait(poll_s)
                    continue
                summary.finished[rid] = execute_run(
                    engine,
                    rid,
                    summary.worker_id,
                    trainer_spec=trainer_spec,
                    device=device,
                    stop=stop,
                    sink=sink,
                    heartbeat_s=heartbeat_s,
                    storage=storage,
                )
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            engine.dispose()
    summary.interrupted = summary.interrupted or stop.is_set()
    return summary


# --------------------------------------------------------------------------- several workers


def _process_main(db_url: str, kwargs: dict[str, Any], events: Any) -> None:
    # Own process group: a terminal's Ctrl-C reaches only the parent, which forwards
    # exactly one SIGINT (a second one would interrupt the run hard).
    with contextlib.suppress(OSError):
        os.setpgrp()

    def sink(ev: dict[str, Any]) -> None:
        ev["worker"] = os.getpid()
        events.put(ev)

    summary = run_worker(db_url, sink=sink, **kwargs)
    events.put({"type": "worker_done", "worker": os.getpid(), "finished": summary.finished})


def run_runs(
    db_url: str,
    run_ids: list[int],
    *,
    workers: int = 1,
    trainer_spec: str | None = None,
    device: str | None = None,
    sink: Sink | None = None,
    heartbeat_s: float | None = None,
    stale_after_s: float | None = None,
    storage: Storage | None = None,
) -> dict[int, str]:
    """Execute queued ``run_ids`` with ``workers`` worker processes (1: in this process).
    Returns run id -> final status. Ctrl-C stops every run cleanly (cancelled)."""
    kwargs: dict[str, Any] = dict(
        run_ids=run_ids,
        trainer_spec=trainer_spec,
        device=device,
        heartbeat_s=heartbeat_s,
        stale_after_s=stale_after_s,
        storage=storage,
    )
    if workers < 1:
        raise ValueError(f"workers = {workers}: need at least 1 worker process")
    if workers == 1:
        return run_worker(db_url, sink=sink, **kwargs).finished
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fork + torch threads + sqlite connections = trouble
    events = ctx.Queue()
    procs = [
        ctx.Process(target=_process_main, args=(db_url, kwargs, events), daemon=False)
        for _ in range(workers)
    ]
    # each worker's trainer takes a second core for its update thread only if there are
    # two per run (torcs_lab.training.cores); spawned children copy the environment
    with environment(ENV_RUNS_AT_ONCE, str(workers)):
        for p in procs:
            p.start()
    finished: dict[int, str] = {}

    def drain(timeout: float) -> None:
        import queue as _q

        try:
            ev = events.get(timeout=timeout)
        except _q.Empty:
            return
        if ev.get("type") == "worker_done":
            finished.update(ev["finished"])
        elif ev.get("type") == "end":
            finished[ev["run"]] = ev["status"]
        if sink:
            sink(ev)

    while True:
        try:
            if not any(p.is_alive() for p in procs):
                break
            drain(0.2)
        except KeyboardInterrupt:
            # Each Ctrl-C is passed on: the first asks the runs to stop cleanly, a second
            # one interrupts them at once (both end cancelled).
            for p in procs:
                if p.is_alive() and p.pid:
                    with contextlib.suppress(OSError):
                        os.kill(p.pid, signal.SIGINT)
    for _ in range(50):
        drain(0.01)
    for p in procs:
        p.join()
    return finished
