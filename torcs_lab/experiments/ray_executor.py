"""The Ray executor: every run is a Ray task, trained on any node that has TORCS.

``execute_on_ray`` is what ``torcs-lab run EXP --executor ray`` and ``torcs-lab worker
--executor ray`` call. The database stays the record: each task claims its run from the
queue, records every episode, heartbeat and its final status through the same code as
the local executor (``runner.execute_run``), and writes the node it runs on into
``runs.nodes`` (one entry per attempt). Ray only places the tasks and starts them again.

- Resources: a task asks for ``run_cpus`` CPUs (1), ``run_gpus`` GPUs (0) and a sliver
  of the custom resource ``torcs`` (``cluster.TORCS_RESOURCE``), so only nodes that
  advertise it take runs.
- Node failures: a task whose node (or worker process) dies is started again by Ray on
  another node, at most ``max_attempts - 1`` times (``max_retries``). The new attempt
  finds the run still marked running by the dead one (its worker id carries the
  submission's key: Ray starts an attempt again only once the last one is dead),
  re-queues it to resume and claims it: the run continues from its last checkpoint
  (``--storage`` every node sees), the episodes up to it stay as they were, later ones
  are replaced. Once the retries are used up the run is marked failed (resumable).
- Ctrl-C: the first asks every task to stop cleanly (checkpoint at the start of the
  episode in flight, marked cancelled, ``--resume`` continues exactly), the second
  interrupts them at once (still cancelled), the third stops waiting for them.
- Progress: tasks send their events (start, progress, warnings, end) to a small actor
  on the driver's node, which the driver drains into the same display as the local
  executor's.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from typing import Any

from sqlalchemy import select

from torcs_lab.db.engine import open_engine, sqlite_path
from torcs_lab.db.models import Experiment, Run
from torcs_lab.experiments.cluster import RUN_TORCS_UNITS, TORCS_RESOURCE
from torcs_lab.experiments.context import Sink, StopFlag
from torcs_lab.experiments.queue import (
    DEFAULT_MAX_ATTEMPTS,
    claim_next,
    end_dead_attempt,
    requeue_stale,
    take_over_dead_attempt,
)
from torcs_lab.experiments.storage import Storage
from torcs_lab.experiments.workers import default_stale_s, process_space
from torcs_lab.paths import results_dir
from torcs_lab.training.cores import ENV_UPDATE_THREAD, environment

EVENT_FLUSH_S = 0.25  # how often a task sends its events and asks whether to stop


def absolute_db_url(url: str) -> str:
    """A SQLite URL with an absolute path: Ray's workers do not start in this folder."""
    path = sqlite_path(url)
    return f"sqlite:///{path.resolve()}" if path is not None else url


@dataclass(frozen=True)
class RayOptions:
    run_cpus: float = 1.0
    run_gpus: float = 0.0
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    storage: Storage = field(default_factory=Storage)
    max_in_flight: int | None = None  # --workers: at most this many runs at once


@dataclass(frozen=True)
class TaskSpec:
    """What one task needs to train one run (pickled to the node)."""

    db_url: str
    run_id: int
    key: str  # the submission's key: in the worker id of every attempt
    trainer_spec: str | None
    device: str | None
    storage: Storage
    heartbeat_s: float | None


def ray_worker_id(node_id: str, key: str) -> str:
    """``host:pid:ray.<node8>.<key>:space``: a worker id as the queue knows them (so
    ``runs`` tells a dead attempt of this machine at once) that names the node and the
    submission."""
    return f"{socket.gethostname()}:{os.getpid()}:ray.{node_id[:8]}.{key}:{process_space()}"


def key_marker(key: str) -> str:
    return f".{key}:"


# --------------------------------------------------------------------------- events


class EventHub:
    """An actor on the driver's node: tasks put their events, the driver takes them."""

    def __init__(self) -> None:
        self._events: list[dict[str, Any]] = []

    def put(self, events: list[dict[str, Any]]) -> None:
        self._events.extend(events)

    def take(self) -> list[dict[str, Any]]:
        out, self._events = self._events, []
        return out


class _Relay:
    """In a task: buffers the run's events and sends them to the hub every
    ``EVENT_FLUSH_S`` from a thread. Never waits for the hub (``ray.get`` in a task lends
    its CPU to another task meanwhile: the node would train more runs than it has CPUs)."""

    def __init__(self, hub: Any):
        self.hub = hub
        self._buf: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="ray-relay")
        self._thread.start()

    def sink(self, ev: dict[str, Any]) -> None:
        with self._lock:
            self._buf.append(ev)

    def _flush(self) -> None:
        with self._lock:
            batch, self._buf = self._buf, []
        if batch:
            self.hub.put.remote(batch)

    def _loop(self) -> None:
        while not self._done.wait(EVENT_FLUSH_S):
            with contextlib.suppress(Exception):
                self._flush()

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=5)
        with contextlib.suppress(Exception):
            self._flush()


# --------------------------------------------------------------------------- the task


def train_run_task(spec: TaskSpec, hub: Any) -> dict[str, Any]:
    """One attempt at one run, on whichever node Ray chose."""
    import ray

    from torcs_lab.experiments.runner import _signals, execute_run, provenance

    entered = time.time()
    # the update thread (torcs_lab.training.cores) wants a core of its own: never in a task
    # given fewer than two, whatever the node's environment says (for this task only: Ray
    # reuses the worker process)
    one_core = ray.get_runtime_context().get_assigned_resources().get("CPU", 1.0) < 2
    node_id = ray.get_runtime_context().get_node_id()
    address = ray.util.get_node_ip_address()
    worker_id = ray_worker_id(node_id, spec.key)
    stop = StopFlag()
    relay = _Relay(hub)
    out: dict[str, Any] = {"run": spec.run_id, "claimed": False, "node": node_id,
                           "entered": entered}
    # The driver's Ctrl-C reaches a running task as ray.cancel: Ray calls the SIGINT
    # handler of the task's main thread, this one: the first asks the run to stop cleanly,
    # a second interrupts it (the local executor's rule).
    with _signals(stop), (environment(ENV_UPDATE_THREAD, "off") if one_core
                          else contextlib.nullcontext()):
        engine = open_engine(spec.db_url)
        try:
            revived = take_over_dead_attempt(
                engine, spec.run_id, key_marker(spec.key),
                "died with its node or worker process; Ray started the run again on node "
                f"{node_id[:8]} ({address})")
            rid = claim_next(engine, worker_id, run_ids=[spec.run_id],
                             provenance=provenance(),
                             attempt={"executor": "ray", "node": node_id, "address": address,
                                      "host": socket.gethostname()})
            if rid is None:
                with engine.connect() as conn:
                    out["status"] = conn.scalar(select(Run.status)
                                                .where(Run.id == spec.run_id))
                return out
            with engine.connect() as conn:
                attempts = conn.scalar(select(Run.attempts).where(Run.id == rid))
            out.update(claimed=True, attempt=attempts, claimed_at=time.time())
            if revived:
                relay.sink({"type": "warning", "run": rid, "message":
                            f"attempt {attempts} on node {node_id[:8]} ({address}): the last "
                            "attempt died with its node or worker; resuming from the last "
                            "checkpoint"})
            status = execute_run(engine, rid, worker_id, trainer_spec=spec.trainer_spec,
                                 device=spec.device, stop=stop, sink=relay.sink,
                                 heartbeat_s=spec.heartbeat_s or _heartbeat_s(),
                                 storage=spec.storage, attempt_log=True)
            out.update(status=status, ended=time.time())
            return out
        finally:
            relay.close()
            engine.dispose()


def _heartbeat_s() -> float:
    from torcs_lab.experiments.runner import default_heartbeat_s

    return default_heartbeat_s()


# --------------------------------------------------------------------------- the driver


@dataclass
class RayRunReport:
    """What ``execute_on_ray`` did: final status per run, and timings per task."""

    finished: dict[int, str] = field(default_factory=dict)
    startup_s: dict[int, float] = field(default_factory=dict)  # submit -> task started
    interrupted: bool = False


def _queued_runs(engine: Any, experiment: str | None) -> list[int]:
    q = select(Run.id).where(Run.status == "queued").order_by(Run.id)
    if experiment is not None:
        q = q.join(Experiment, Run.experiment_id == Experiment.id).where(
            Experiment.name == experiment)
    with engine.connect() as conn:
        return [int(r) for r in conn.scalars(q)]


def execute_on_ray(
    db_url: str,
    run_ids: list[int] | None = None,
    *,
    options: RayOptions | None = None,
    experiment: str | None = None,
    wait: bool = False,
    poll_s: float = 5.0,
    trainer_spec: str | None = None,
    device: str | None = None,
    sink: Sink | None = None,
    heartbeat_s: float | None = None,
    stale_after_s: float | None = None,
    max_runs: int | None = None,
) -> RayRunReport:
    """Train ``run_ids`` (or, without them, whatever is queued, of ``experiment`` if
    given, until the queue is empty; with ``wait`` until stopped) as Ray tasks. Ray must
    be connected (``cluster.connect``). Returns the final status of each run."""
    import ray

    opts = options or RayOptions()
    db_url = absolute_db_url(db_url)
    opts = replace(opts, storage=resolve_storage(opts.storage, db_url))
    engine = open_engine(db_url)
    driver_node = ray.get_runtime_context().get_node_id()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    hub_cls = ray.remote(num_cpus=0)(EventHub)
    strategy = NodeAffinitySchedulingStrategy(driver_node, soft=False)
    hub = hub_cls.options(scheduling_strategy=strategy).remote()
    task = ray.remote(train_run_task)
    key = uuid.uuid4().hex[:10]
    if device is None and opts.run_gpus > 0:
        device = "cuda"
    resources = {TORCS_RESOURCE: RUN_TORCS_UNITS}
    report = RayRunReport()
    pending: dict[Any, int] = {}
    submitted_at: dict[int, float] = {}
    seen: set[int] = set()
    backlog: list[int] = list(run_ids) if run_ids is not None else []
    stale_s = stale_after_s or default_stale_s()

    def submit() -> None:
        if run_ids is None:
            for rid, st in requeue_stale(engine, stale_s, opts.max_attempts):
                if sink:
                    sink({"type": "stale", "run": rid, "status": st})
            backlog.extend(r for r in _queued_runs(engine, experiment) if r not in seen
                           and r not in backlog)
        while backlog and (opts.max_in_flight is None or len(pending) < opts.max_in_flight):
            if max_runs is not None and len(seen) >= max_runs:
                backlog.clear()
                break
            rid = backlog.pop(0)
            seen.add(rid)
            spec = TaskSpec(db_url, rid, key, trainer_spec, device, opts.storage, heartbeat_s)
            ref = task.options(num_cpus=opts.run_cpus, num_gpus=opts.run_gpus,
                               resources=resources, max_retries=opts.max_attempts - 1,
                               retry_exceptions=False, name=f"torcs-lab run{rid}").remote(
                spec, hub)
            pending[ref] = rid
            submitted_at[rid] = time.time()

    def drain() -> None:
        with contextlib.suppress(Exception):
            for ev in ray.get(hub.take.remote(), timeout=10):
                if sink:
                    sink(ev)

    def settle(ref: Any) -> None:
        rid = pending.pop(ref)
        try:
            out = ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            return
        except ray.exceptions.RayTaskError as e:  # our task body raised (not the trainer)
            first = (str(e.cause if hasattr(e, "cause") else e).strip().splitlines()
                     or ["error"])[-1]
            end_dead_attempt(engine, rid, key_marker(key), "failed",
                             f"the Ray task failed: {first}")
            return
        except ray.exceptions.RayError as e:  # worker or node died, retries used up
            why = type(e).__name__
            end_dead_attempt(
                engine, rid, key_marker(key), "failed",
                f"its Ray task died {opts.max_attempts} time(s) ({why}: node lost or worker "
                "crashed); gave up (its checkpoint and episodes are kept: `--resume` "
                "continues it)")
            return
        if out.get("entered") and rid in submitted_at:
            report.startup_s[rid] = out["entered"] - submitted_at[rid]

    level = 0
    try:
        submit()
        last_poll = time.monotonic()
        while pending or (wait and level == 0):
            try:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.2) if pending \
                    else ([], [])
                if not pending:
                    time.sleep(0.2)
                drain()
                for ref in ready:
                    settle(ref)
                if level == 0 and (backlog or (run_ids is None and
                                               time.monotonic() - last_poll >= poll_s)):
                    last_poll = time.monotonic()
                    submit()
                if run_ids is None and not pending and not wait and level == 0:
                    submit()
            except KeyboardInterrupt:
                # 1st: each task stops cleanly (tasks not started yet never start: their
                # runs stay queued); 2nd: interrupted at once; 3rd: killed, and their runs
                # marked cancelled here (a checkpoint of theirs is the resume point)
                level += 1
                report.interrupted = True
                backlog.clear()
                for ref, rid in list(pending.items()):
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=level >= 3)
                    if level >= 3:
                        end_dead_attempt(engine, rid, key_marker(key), "cancelled",
                                         "interrupted (its Ray task was killed)")
                if level >= 3:
                    break
        drain()
    finally:
        with engine.connect() as conn:
            for rid in sorted(seen):
                st = conn.scalar(select(Run.status).where(Run.id == rid))
                if st is not None and st not in ("queued",):
                    report.finished[rid] = st
        with contextlib.suppress(Exception):
            ray.kill(hub)
        engine.dispose()
    return report


def resolve_storage(storage: Storage, db_url: str) -> Storage:
    """The storage tasks get: as given, else the default folder made absolute (``runs/``
    next to a SQLite file, else ``results/runs`` of this folder): Ray's workers do not
    start in this folder."""
    if storage.root or storage.uri:
        return storage
    path = sqlite_path(db_url)
    return Storage(root=(path.resolve().parent if path is not None
                         else results_dir().resolve()) / "runs")
