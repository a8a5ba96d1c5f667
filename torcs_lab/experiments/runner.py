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
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EpisodeRecord, EvaluationRecord, Trainer
from torcs_lab.db import (
    delete_episodes_from,
    delete_evaluations_after,
    record_episode,
    record_evaluation,
)
from torcs_lab.db.engine import open_engine, session_scope
from torcs_lab.db.models import Run
from torcs_lab.experiments.queue import (
    DEFAULT_MAX_ATTEMPTS,
    DEFAULT_STALE_S,  # noqa: F401 - re-exported (the runner's knobs, documented here)
    ENV_STALE_S,  # noqa: F401
    claim_next,
    default_stale_s,
    finish_run,
    heartbeat,
    new_worker_id,
    prepare_start,
    requeue_stale,
    still_owned,
)
from torcs_lab.paths import REPO_ROOT
from torcs_lab.training.checkpoints import CheckpointError

ENV_TRAINER = "TORCS_LAB_TRAINER"
ENV_HEARTBEAT_S = "TORCS_LAB_HEARTBEAT_S"
DEFAULT_HEARTBEAT_S = 10.0

Sink = Callable[[dict[str, Any]], None]
"""Receives progress events: {"type": "start"|"progress"|"end", "run": id, ...}."""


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


class StopFlag:
    """Set by signals (or the caller); shared by a worker and its run contexts."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signals = 0

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` or until set; True when set."""
        return self._event.wait(timeout_s)


class DbRunContext:
    """The runner's ``RunContext``: commits episodes, beats the heartbeat, stops on demand."""

    def __init__(
        self,
        engine: Engine,
        run_id: int,
        worker_id: str,
        checkpoint_dir: Path,
        resume: bool,
        stop: StopFlag,
        sink: Sink | None,
        heartbeat_s: float,
        run_uid: str = "",
    ):
        self.engine = engine
        self.run_id = run_id
        self.run_uid = run_uid  # runs.uid: recorded in (and checked against) checkpoints
        self.worker_id = worker_id
        self.checkpoint_dir = checkpoint_dir
        self.resume = resume
        self._stop = stop
        self._sink = sink
        self._heartbeat_s = heartbeat_s
        self._lock = threading.Lock()
        self._last_beat = time.monotonic()
        self._last_progress = 0.0
        self.cancelled = False  # `torcs-lab cancel`
        self.lost = False  # the run was taken from us (re-queued as stale)
        self.steps_done = 0
        self.episodes = 0
        self._thread_stop = threading.Event()
        self._thread = threading.Thread(
            target=self._beat_loop, daemon=True, name=f"heartbeat-run{run_id}"
        )

    # --- lifecycle
    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._thread_stop.set()
        self._thread.join(timeout=5)

    def _beat_loop(self) -> None:
        # A trainer stuck in a long step (TORCS start-up) still looks alive; a dead
        # process does not, which is what stale detection is for.
        while not self._thread_stop.wait(self._heartbeat_s):
            with contextlib.suppress(Exception):
                self._beat()

    def _beat(self) -> None:
        with self._lock:
            b = heartbeat(self.engine, self.run_id, self.worker_id, self.steps_done)
            self._last_beat = time.monotonic()
        if not b.owned:
            self.lost = True
        if b.cancel:
            self.cancelled = True

    # --- RunContext
    def record_episode(self, episode: EpisodeRecord) -> None:
        """Commit the episode in the same transaction that checks we still hold the run
        (and beats its heartbeat): a worker whose run was re-queued and taken over never
        writes into it again."""
        if self.lost:
            return
        steps = episode.global_step + episode.length
        with self._lock, session_scope(self.engine) as s:
            if not still_owned(s, self.run_id, self.worker_id, steps):
                self.lost = True
                return
            record_episode(s, self.run_id, episode)
            cancel = s.scalar(select(Run.cancel_requested).where(Run.id == self.run_id))
            self._last_beat = time.monotonic()
        self.episodes = episode.index + 1
        self.steps_done = steps
        if cancel:
            self.cancelled = True

    def warn(self, message: str) -> None:
        """A one-line warning for the user (shown by the CLI's progress display)."""
        if self._sink is not None:
            self._sink({"type": "warning", "run": self.run_id, "message": message})
        else:
            print(f"warning: run{self.run_id}: {message}", file=sys.stderr, flush=True)

    def record_evaluations(self, evaluations: list[EvaluationRecord]) -> None:
        with self._lock:
            for ev in evaluations:
                record_evaluation(self.engine, self.run_id, ev)
        self._beat()

    def resumed(self, next_episode: int, global_step: int) -> None:
        with self._lock:
            delete_episodes_from(self.engine, self.run_id, next_episode)
            delete_evaluations_after(self.engine, self.run_id, global_step)
        self.episodes = next_episode
        self.steps_done = global_step
        if self._sink is not None and (next_episode or global_step):
            self._sink({"type": "resumed", "run": self.run_id, "episode": next_episode,
                        "step": global_step})

    def heartbeat(self) -> None:
        if time.monotonic() - self._last_beat >= self._heartbeat_s:
            self._beat()

    def should_stop(self) -> bool:
        return self._stop.is_set() or self.cancelled or self.lost

    def progress(self, step: int, total: int, **fields: object) -> None:
        self.steps_done = int(step)  # may go back: a run stopped mid-episode forgets it
        now = time.monotonic()
        if self._sink is None or (now - self._last_progress < 0.2 and step < total):
            return
        self._last_progress = now
        self._sink(
            {
                "type": "progress",
                "run": self.run_id,
                "step": int(step),
                "total": int(total),
                "fields": dict(fields),
            }
        )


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
) -> str:
    """Train one claimed run to its final status (done / failed / cancelled)."""
    with engine.connect() as conn:
        row = conn.execute(select(Run.config, Run.resume).where(Run.id == run_id)).one()
    config = RunConfig.model_validate(row.config)
    resume = bool(row.resume)
    status, error = "done", None
    try:
        cdir = prepare_start(engine, run_id, resume)
    except Exception as e:  # noqa: BLE001 - e.g. a folder that is another run's
        status, error = "failed", f"{type(e).__name__}: {e}"
        finish_run(engine, run_id, worker_id, status, error)
        if sink:
            sink({"type": "end", "run": run_id, "status": status, "error": error})
        return status
    with engine.connect() as conn:
        uid = conn.scalar(select(Run.uid).where(Run.id == run_id)) or ""
    ctx = DbRunContext(engine, run_id, worker_id, cdir, resume, stop, sink, heartbeat_s,
                       run_uid=uid)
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
) -> dict[int, str]:
    """Execute queued ``run_ids`` with ``workers`` worker processes (1: in this process).
    Returns run id -> final status. Ctrl-C stops every run cleanly (cancelled)."""
    kwargs: dict[str, Any] = dict(
        run_ids=run_ids,
        trainer_spec=trainer_spec,
        device=device,
        heartbeat_s=heartbeat_s,
        stale_after_s=stale_after_s,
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
