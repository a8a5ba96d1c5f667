"""Sweeps with Ray Tune: ``torcs-lab tune EXP`` (the ``[experiments.EXP.tune]`` table).

Every trial is one run in the database (experiment ``EXP.tune-STUDY``, variant = the
trial's id; ``study.study_experiment``), queued and trained by the same code as any
run: ``runner.execute_run`` records its episodes, heartbeats and final status, its
checkpoints go to ``--storage``. The trial (``TorcsTrial``, a class ``Trainable``)
trains its run in a thread and hands Tune one result per episode (or per periodic
evaluation, for the ``eval_*`` metrics); when the scheduler (ASHA) stops a trial, the run
stops cleanly at once (checkpoint at the start of the episode in flight, marked
cancelled, with "stopped early" in its error column).

A stopped study resumes: Tune's own state lives in ``STORAGE/tune/EXP.tune-STUDY`` and
``torcs-lab tune EXP`` restores it (``Tuner.restore``); an unfinished trial's run
continues from its checkpoint (``queue_runs(resume=True)``), a finished one is not
trained again. A trial whose node dies is started again by Tune (``max_failures``) and
its run resumes from its last checkpoint, like any run of the Ray executor.

Import this module only after ``cluster.connect`` (Ray reads its environment when it is
imported).
"""

from __future__ import annotations

import contextlib
import queue
import socket
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray
from ray import tune
from sqlalchemy import Engine, func, select, update

from torcs_lab.common.config import RunConfig
from torcs_lab.db.engine import open_engine
from torcs_lab.db.models import Evaluation, Experiment, Run
from torcs_lab.experiments.cluster import RUN_TORCS_UNITS, TORCS_RESOURCE
from torcs_lab.experiments.context import StopFlag
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.experiments.queue import claim_next, queue_runs, take_over_dead_attempt
from torcs_lab.experiments.ray_executor import key_marker, ray_worker_id
from torcs_lab.experiments.storage import MirroredRunContext, Storage, is_uri
from torcs_lab.experiments.study import StudySpec, TrialMetrics, get_key, trial_config

EARLY_STOP_NOTE = "stopped early by the {scheduler} scheduler at step {step:,}"


@dataclass(frozen=True)
class TrialJob:
    """What every trial of a study shares (pickled to the trials' nodes)."""

    db_url: str
    experiment: str  # the file's experiment (EXP)
    study: str
    study_experiment: str  # EXP.tune-STUDY
    description: str
    base_config: dict[str, Any]  # the variant's config at the experiment's budget
    steps: int | None  # --steps
    metric: str
    trainer_spec: str | None
    device: str | None
    storage: Storage
    heartbeat_s: float | None = None


def trial_key(trial_id: str) -> str:
    return f"trial-{trial_id}"


class _TrialContext(MirroredRunContext):
    """The run's context in a trial: also turns episodes and evaluations into results."""

    outbox: queue.Queue[tuple[str, Any]]
    metrics: TrialMetrics
    metric: str

    def record_episode(self, episode: Any) -> None:
        super().record_episode(episode)
        if self.lost:
            return
        res = self.metrics.episode(episode.episode_return, episode.global_step + episode.length,
                                   episode.index)
        if not self.metric.startswith("eval_"):
            self.outbox.put(("result", res))

    def record_evaluations(self, evaluations: list[Any]) -> None:
        super().record_evaluations(evaluations)
        step = max((e.step or 0 for e in evaluations), default=self.steps_done)
        res = self.metrics.evaluation(evaluations, step)
        if res is not None and self.metric.startswith("eval_"):
            self.outbox.put(("result", res))


def run_metrics(engine: Engine, run_id: int, eval_tracks: list[str]) -> dict[str, Any]:
    """A run's metrics from the database (a finished trial, the table of a study)."""
    with engine.connect() as conn:
        row = conn.execute(select(Run.smoothed_return, Run.last_return, Run.steps_done,
                                  Run.n_episodes).where(Run.id == run_id)).one()
        out: dict[str, Any] = {"steps": int(row.steps_done or 0),
                               "episodes": int(row.n_episodes or 0)}
        if row.smoothed_return is not None:
            out["smoothed_return"] = float(row.smoothed_return)
        if row.last_return is not None:
            out["return"] = float(row.last_return)
        last = conn.scalar(select(func.max(Evaluation.step)).where(
            Evaluation.run_id == run_id, Evaluation.step.is_not(None)))
        if last is not None and eval_tracks:
            evs = conn.execute(select(Evaluation.distance_before_offroad_m, Evaluation.laps)
                               .where(Evaluation.run_id == run_id, Evaluation.step == last,
                                      Evaluation.track.in_(eval_tracks))).all()
            if evs:
                out["eval_distance"] = sum(e[0] for e in evs) / len(evs)
                out["eval_laps"] = sum(e[1] for e in evs) / len(evs)
    return out


class TorcsTrial(tune.Trainable):
    """One trial: one run of the study, trained in a thread; one result per episode."""

    def setup(self, config: dict[str, Any], job: TrialJob | None = None) -> None:
        assert job is not None
        self.job = job
        self.params = dict(config)
        self.engine = open_engine(job.db_url)
        self.stop_flag = StopFlag()
        self.outbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.thread: threading.Thread | None = None
        self.last: dict[str, Any] = {}
        self.ended: str | None = None
        cfg = trial_config(RunConfig.model_validate(job.base_config), self.params, job.steps)
        self.eval_tracks = list(cfg.eval_tracks)
        shown = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in sorted(self.params.items()))
        note = f"trial {self.trial_id} of study {job.study} of {job.experiment}: {shown}"
        if job.steps is not None and job.steps != job.base_config.get("steps"):
            note += f" (--steps {job.steps})"
        planned = PlannedRun(job.study_experiment, self.trial_id, cfg.seed, cfg, note)
        key = trial_key(self.trial_id)
        with self.engine.connect() as conn:  # a trial started again continues its run
            again = conn.scalar(
                select(func.count(Run.id)).join(Experiment, Run.experiment_id == Experiment.id)
                .where(Experiment.name == job.study_experiment, Run.variant == self.trial_id,
                       Run.config_hash == cfg.config_hash())) > 0
        res = queue_runs(self.engine, [planned], resume=again,
                         descriptions={job.study_experiment: job.description})
        self.run_id = (res.done + res.queued + res.waiting)[0]
        if res.waiting:  # still marked running: by this trial's last (dead) actor?
            take_over_dead_attempt(
                self.engine, self.run_id, key_marker(key),
                "died with its node or worker process; Tune started the trial again")
        if res.done:
            self.ended = "done"
            self.last = run_metrics(self.engine, self.run_id, self.eval_tracks)
            return
        node_id = ray.get_runtime_context().get_node_id()
        self.worker_id = ray_worker_id(node_id, key)
        self.attempt = {"executor": "ray-tune", "node": node_id,
                        "address": ray.util.get_node_ip_address(),
                        "host": socket.gethostname(), "trial": self.trial_id}
        self.thread = threading.Thread(target=self._train, daemon=True,
                                       name=f"trial-{self.trial_id}")
        self.thread.start()

    def _train(self) -> None:
        from torcs_lab.experiments.runner import default_heartbeat_s, execute_run, provenance

        status = "lost"
        try:
            rid = claim_next(self.engine, self.worker_id, run_ids=[self.run_id],
                             provenance=provenance(), attempt=self.attempt)
            if rid is None:
                return
            cls = type("TrialContext", (_TrialContext,), {
                "outbox": self.outbox, "metrics": TrialMetrics(self.eval_tracks),
                "metric": self.job.metric})
            status = execute_run(self.engine, rid, self.worker_id,
                                 trainer_spec=self.job.trainer_spec, device=self.job.device,
                                 stop=self.stop_flag, sink=None,
                                 heartbeat_s=self.job.heartbeat_s or default_heartbeat_s(),
                                 storage=self.job.storage, context_class=cls,
                                 attempt_log=True)
        except Exception as e:  # noqa: BLE001 - reported as the trial's error
            status = f"error: {type(e).__name__}: {e}"
        finally:
            self.outbox.put(("end", status))

    def step(self) -> dict[str, Any]:
        while self.ended is None:
            try:
                kind, payload = self.outbox.get(timeout=1.0)
            except queue.Empty:
                if self.thread is not None and not self.thread.is_alive() and \
                        self.outbox.empty():
                    self.ended = "lost"
                continue
            if kind == "result":
                self.last = {**payload, "run": self.run_id}
                return dict(self.last)
            self.ended = str(payload)
        if self.ended == "failed" or self.ended.startswith("error"):
            with self.engine.connect() as conn:
                error = conn.scalar(select(Run.error).where(Run.id == self.run_id)) or ""
            first = (error.strip().splitlines() or [self.ended])[0]
            raise RuntimeError(f"run{self.run_id} {self.ended}: {first}")
        final = run_metrics(self.engine, self.run_id, self.eval_tracks)
        return {**self.last, **final, "run": self.run_id, "status": self.ended, "done": True}

    def save_checkpoint(self, checkpoint_dir: str) -> dict[str, Any]:
        # The trial's state is its run: the database and the run's own checkpoints.
        return {"run": self.run_id}

    def load_checkpoint(self, checkpoint: Any) -> None:
        pass  # setup() found the run (and resumes it from its own checkpoint)

    def cleanup(self) -> None:
        # Tune stops the trial: the scheduler stopped it early, or the study is stopped.
        # Either way the run stops cleanly now (resumable) before the actor goes.
        self.stop_flag.set()
        if self.thread is not None:
            self.thread.join(timeout=300)
        self.engine.dispose()


# --------------------------------------------------------------------------- the driver


@dataclass
class StudyReport:
    experiment: str  # EXP.tune-STUDY
    path: str  # Tune's state
    restored: bool
    interrupted: bool
    rows: list[dict[str, Any]] = field(default_factory=list)  # one per trial, best first


def _sampler(d: Any) -> Any:
    if d.kind == "uniform":
        return tune.uniform(*d.values)
    if d.kind == "loguniform":
        return tune.loguniform(*d.values)
    if d.kind == "randint":
        return tune.randint(*d.values)
    if d.kind == "choice":
        return tune.choice(list(d.values))
    return tune.grid_search(list(d.values))


def tune_storage_path(storage: Storage, db_url: str) -> str:
    """Where Tune keeps a study's state: ``STORAGE/tune`` (default: ``tune/`` next to a
    SQLite file, else ``results/tune``)."""
    from torcs_lab.db.engine import sqlite_path
    from torcs_lab.paths import results_dir

    if storage.uri:
        return storage.uri.rstrip("/") + "/tune"
    if storage.root:
        return str(storage.root / "tune")
    path = sqlite_path(db_url)
    return str((path.resolve().parent if path is not None else results_dir().resolve())
               / "tune")


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class _Lines(tune.Callback):
    """One line per trial event for the user (Tune's own tables are off). Pickled with
    the study's state: it keeps the database URL, not a connection."""

    def __init__(self, db_url: str) -> None:
        self.db_url = db_url
        self._engine: Engine | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"db_url": self.db_url, "_engine": None}

    def _status(self, run_id: Any) -> str | None:
        with contextlib.suppress(Exception):
            if self._engine is None:
                self._engine = open_engine(self.db_url)
            with self._engine.connect() as conn:
                return conn.scalar(select(Run.status).where(Run.id == int(run_id)))
        return None

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in sorted(trial.config.items()))
        _say(f"trial {trial.trial_id}: started ({params})")

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        r = trial.last_result or {}
        run = r.get("run")
        how = "done" if run is not None and self._status(run) == "done" else "stopped early"
        _say(f"trial {trial.trial_id} ({f'run{run}' if run is not None else 'its run'}): "
             f"{how} at step {r.get('steps', 0):,}")

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        _say(f"trial {trial.trial_id}: failed ({trial.error_file or 'see its run'})")


def run_study(job: TrialJob, spec: StudySpec, *, state_root: str, restart: bool = False,
              say: Any = _say) -> StudyReport:
    """Run (or resume) the study (Tune's state under ``state_root``, see
    ``tune_storage_path``); returns every trial's row, best first."""
    import logging
    import os

    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator

    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: Tune prints nothing
    for noisy in ("ray.tune.utils.callback",  # "TensorboardX is not installed"
                  "ray.tune.analysis.experiment_analysis"):  # a trial without results yet
        logging.getLogger(noisy).setLevel(logging.ERROR)
    root = state_root
    name = job.study_experiment
    path = f"{root.rstrip('/')}/{name}"
    budget = job.steps or int(job.base_config["steps"])
    resources = tune.PlacementGroupFactory(
        [{"CPU": spec.cpu, "GPU": spec.gpu, TORCS_RESOURCE: RUN_TORCS_UNITS}])
    trainable = tune.with_resources(tune.with_parameters(TorcsTrial, job=job), resources)
    if restart:
        _delete_state(path)
    restored = tune.Tuner.can_restore(path)
    if restored:
        say(f"resuming study {name} from {path}")
        tuner = tune.Tuner.restore(path, trainable=trainable, resume_unfinished=True,
                                   resume_errored=True)
    else:
        if spec.scheduler == "asha":  # grace_steps is at the experiment's budget
            base_steps = int(job.base_config["steps"])
            grace = (int(round(spec.grace_steps * budget / base_steps)) if spec.grace_steps
                     else budget // 8) or 1
            scheduler: Any = ASHAScheduler(time_attr="steps", max_t=budget,
                                           grace_period=min(grace, budget),
                                           reduction_factor=spec.reduction_factor)
        else:
            scheduler = FIFOScheduler()
        tuner = tune.Tuner(
            trainable,
            param_space={d.key: _sampler(d) for d in spec.space},
            tune_config=tune.TuneConfig(
                metric=spec.metric, mode=spec.mode, num_samples=spec.trials,
                scheduler=scheduler,
                search_alg=BasicVariantGenerator(random_state=spec.search_seed,
                                                 max_concurrent=spec.concurrent or 0)),
            run_config=tune.RunConfig(
                name=name, storage_path=root, verbose=0,
                failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                callbacks=[_Lines(job.db_url)]),
        )
    tuner.fit()
    # What the study's saved state says (an interrupted study saves its unfinished trials
    # as PENDING, to resume; in memory they all look terminated by then).
    trials = list(tune.ExperimentAnalysis(path).trials)
    interrupted = any(t.status not in ("TERMINATED", "ERROR") for t in trials)
    engine = open_engine(job.db_url)
    try:
        _note_early_stops(engine, trials, spec)
        rows = study_rows(engine, name, spec)
    finally:
        engine.dispose()
    return StudyReport(name, path, restored, interrupted, rows)


def _delete_state(path: str) -> None:
    import shutil

    if is_uri(path):
        import pyarrow.fs as pafs

        fs, p = pafs.FileSystem.from_uri(path)
        with contextlib.suppress(Exception):
            fs.delete_dir(p)
    else:
        shutil.rmtree(Path(path), ignore_errors=True)


def _note_early_stops(engine: Engine, trials: list[Any], spec: StudySpec) -> None:
    """A trial the scheduler stopped (terminated without reaching its budget): its run,
    stopped cleanly and marked cancelled, says so."""
    sched = "ASHA" if spec.scheduler == "asha" else spec.scheduler
    for t in trials:
        r = t.last_result or {}
        if t.status != "TERMINATED" or "run" not in r:
            continue
        with engine.begin() as conn:
            row = conn.execute(select(Run.status, Run.steps_done)
                               .where(Run.id == int(r["run"]))).one_or_none()
            if row is None or row.status != "cancelled":
                continue
            conn.execute(update(Run).where(Run.id == int(r["run"]),
                                           Run.status == "cancelled").values(
                error=EARLY_STOP_NOTE.format(scheduler=sched, step=int(row.steps_done or 0))
                + " (its checkpoint is kept)"))


def study_rows(engine: Engine, study_experiment: str, spec: StudySpec) -> list[dict[str, Any]]:
    """One row per trial of the study (from the database), best first: run, trial,
    status, steps, the trial's values of the space, the metric and the others."""
    with engine.connect() as conn:
        runs = conn.execute(
            select(Run.id, Run.variant, Run.status, Run.steps_done, Run.steps, Run.config,
                   Run.error)
            .join(Experiment, Run.experiment_id == Experiment.id)
            .where(Experiment.name == study_experiment).order_by(Run.id)).all()
    rows = []
    for r in runs:
        m = run_metrics(engine, r.id, list(r.config.get("eval_tracks", [])))
        rows.append({"run": r.id, "trial": r.variant, "status": r.status,
                     "steps": int(r.steps_done or 0), "budget": int(r.steps),
                     "early": bool(r.error and "stopped early" in r.error),
                     "params": {d.key: get_key(r.config, d.key) for d in spec.space},
                     "metric": m.get(spec.metric), **{k: v for k, v in m.items()
                                                       if k not in ("steps",)}})
    sign = -1.0 if spec.mode == "max" else 1.0  # best first: trials that ran their budget
    rows.sort(key=lambda row: (row["metric"] is None, row["status"] != "done",
                               sign * (row["metric"] if row["metric"] is not None else 0.0)))
    return rows
