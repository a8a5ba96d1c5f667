"""``torcs-lab run``, ``queue``, ``worker`` and ``cancel``: putting runs in the queue and
training them.

Runs are named as ``runs`` prints them (``run12``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import typer

from torcs_lab.cli.options import (
    Device,
    console,
    db_option,
    db_url,
    device_option,
    err,
    experiments_option,
    fail,
    load_experiments_file,
    open_db,
    parse_seeds,
    run_argument,
    run_id,
    shown_db_url,
    trainer_option,
    warn,
)

EXPERIMENT_HELP = "Experiment name in the experiments file."

Executor = Literal["local", "ray"]


def executor_option() -> Any:
    return typer.Option(
        "local", "--executor",
        help="Who trains the runs: local worker processes on this machine, or Ray tasks on "
        "a Ray cluster (`pip install -e '.[ray]'`; docs/cluster.md).")


def ray_address_option() -> Any:
    return typer.Option(
        None, "--ray-address", metavar="ADDRESS",
        help="With --executor ray: join the Ray cluster at HOST:PORT (`ray start --head` "
        "prints it; or auto). Default: start a local Ray on 127.0.0.1 for this command.")


def run_cpus_option() -> Any:
    return typer.Option(1.0, "--run-cpus", min=0.0,
                        help="With --executor ray: CPUs each run asks for.")


def run_gpus_option() -> Any:
    return typer.Option(0.0, "--run-gpus", min=0.0,
                        help="With --executor ray: GPUs each run asks for (> 0: --device "
                        "defaults to cuda).")


def storage_option() -> Any:
    return typer.Option(
        None, "--storage", metavar="PATH_OR_URI",
        help="Where new runs keep their checkpoints: a folder (shared by every node on a "
        "cluster) or an object store URI (s3://, gs://, hdfs://, file://; pyarrow.fs). "
        "Default: runs/ next to a SQLite file, else results/runs. Recorded per run.")


def ray_dashboard_option() -> Any:
    return typer.Option(False, "--ray-dashboard",
                        help="With a local Ray: start its dashboard (on 127.0.0.1).")


class _RayRequest:
    """``--executor ray``: everything checked, then connected, before anything is queued."""

    def __init__(self, address: str | None, run_cpus: float, run_gpus: float,
                 storage: str | None, dashboard: bool, db: str | None,
                 max_attempts: int = 3, workers: int | None = None):
        from torcs_lab.experiments.cluster import ClusterError, check_cluster_for, connect
        from torcs_lab.experiments.ray_executor import RayOptions
        from torcs_lab.experiments.storage import StorageError, parse_storage

        if run_cpus <= 0 and run_gpus <= 0:
            raise fail("--run-cpus 0 --run-gpus 0: a run needs a CPU or a GPU")
        try:
            st = parse_storage(storage)
        except StorageError as e:
            raise fail(str(e)) from None
        self.options = RayOptions(run_cpus=run_cpus, run_gpus=run_gpus,
                                  max_attempts=max_attempts, storage=st,
                                  max_in_flight=workers)
        try:
            self.cluster = connect(address, dashboard=dashboard)
        except ClusterError as e:
            raise fail(str(e)) from None
        try:
            check_cluster_for(self.cluster, db_url(db))
        except ClusterError as e:
            self.close()
            raise fail(str(e)) from None
        console.print(self.cluster.describe(), highlight=False)
        if len(self.cluster.nodes) > 1 and st.root is None and st.uri is None:
            warn("checkpoints go to the default folder of each node: unless it is shared, "
                 "a run that resumes on another node starts over; give --storage (a "
                 "shared folder or an object store URI)")

    def close(self) -> None:
        from torcs_lab.experiments.cluster import disconnect

        disconnect()


def _queue(
    experiment: str,
    variant: list[str] | None,
    seeds: str | None,
    steps: int | None,
    resume: bool,
    experiments: Path,
    db: str | None,
    *,
    workers: int | None = None,
    device: str | None = None,
    reuse: bool = True,
) -> tuple[Any, Any]:
    """Queue the runs of ``experiment`` not done yet; prints what it did. Everything it
    was given is checked before anything is queued."""
    from torcs_lab.db.errors import DatabaseError
    from torcs_lab.experiments.queue import queue_runs
    from torcs_lab.experiments.requests import RunRequestError, check_run_request

    seed_list = parse_seeds(seeds)
    try:
        check_run_request(workers=workers, seeds=seed_list, steps=steps, device=device,
                          db_url=db)
    except (RunRequestError, DatabaseError) as e:
        raise fail(str(e)) from None
    exps = load_experiments_file(experiments)
    try:
        exp = exps.get(experiment)
        planned = exp.runs(variants=variant or None, seeds=seed_list, steps=steps)
    except (KeyError, ValueError) as e:
        raise fail(str(e).strip("'\"")) from e
    engine = open_db(db)
    if reuse:
        from torcs_lab.experiments.reuse import copy_identical_runs

        for c in copy_identical_runs(engine, planned, {exp.name: exp.description}):
            console.print(f"run{c.run_id}: {c.note}", highlight=False)
    res = queue_runs(engine, planned, descriptions={exp.name: exp.description}, resume=resume)
    for msg in res.messages:
        console.print(msg, highlight=False)
    for ids, what in (
        (res.done, f"skipped {len(res.done)} run(s) already done with the same config"),
        (res.waiting, f"{len(res.waiting)} run(s) already queued or running"),
        (res.queued, f"queued {len(res.queued)} run(s) of {experiment}"),
    ):
        if ids:
            console.print(f"{what}: " + ", ".join(f"run{i}" for i in ids))
    return engine, res


def _names(engine: Any) -> Any:
    """run id -> "run12 experiment/variant s0" for the progress display."""
    from torcs_lab.db import get_run

    cache: dict[int, str] = {}

    def name(rid: int) -> str:
        if rid not in cache:
            try:
                r = get_run(engine, rid)
                cache[rid] = f"{r.name} {r.experiment}/{r.variant} s{r.seed}"
            except LookupError:
                cache[rid] = f"run{rid}"
        return cache[rid]

    return name


def _print_finished(finished: dict[int, str], resume_with: str | None = None) -> int:
    """Each run's final status; the exit code: 1 if any failed, 130 if any was cancelled.
    ``resume_with``: the command that continues cancelled runs (one line says so)."""
    for rid, st in sorted(finished.items()):
        style = {"done": "green", "failed": "red"}.get(st, "yellow")
        console.print(f"run{rid}: [{style}]{st}[/{style}]")
    stopped = [f"run{rid}" for rid, st in sorted(finished.items()) if st == "cancelled"]
    if stopped and resume_with:
        console.print(f"{', '.join(stopped)} stopped with a checkpoint at the start of the "
                      f"episode in flight; `{resume_with}` continues exactly from there",
                      highlight=False)
    if "failed" in finished.values():
        return 1
    if "cancelled" in finished.values():
        return 130
    return 0


def run_cmd(
    experiment: str = typer.Argument(..., metavar="EXPERIMENT", help=EXPERIMENT_HELP),
    variant: list[str] = typer.Option(
        None, "--variant", "-v", metavar="VARIANT", help="Only this variant (repeat for several)."
    ),
    seeds: str = typer.Option(
        None, "--seeds", metavar="SEEDS", help="Seeds to run, e.g. 0,1,2 (default: the file's)."
    ),
    steps: int = typer.Option(
        None,
        "--steps",
        min=1,
        help="Override every run's step budget (scaled-down runs; noted in the run).",
    ),
    workers: int = typer.Option(
        None,
        "--workers",
        "-k",
        min=1,
        help="Worker processes, each with its own simulator (default: min(runs, cores)).",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue unfinished runs from their last checkpoint instead of restarting them.",
    ),
    reuse: bool = typer.Option(
        True, "--reuse/--no-reuse",
        help="A run whose config is already done in another experiment is recorded as a "
        "copy of that run (episodes, evaluations) instead of training it again.",
    ),
    device: Device | None = device_option(None, "Torch device (default: the run's config)."),
    executor: Executor = executor_option(),
    ray_address: str = ray_address_option(),
    run_cpus: float = run_cpus_option(),
    run_gpus: float = run_gpus_option(),
    storage: str = storage_option(),
    ray_dashboard: bool = ray_dashboard_option(),
    experiments: Path = experiments_option(),
    db: str = db_option(),
    trainer: str = trainer_option(),
) -> None:
    """Queue the runs of EXPERIMENT that are not done yet and train them now.

    A run already done with the same experiment, variant, seed and config hash is skipped.
    Ctrl-C stops cleanly: the runs in progress checkpoint and are marked cancelled; every
    episode recorded so far is kept (`--resume` continues them later). With `--executor
    ray` each run is a Ray task on a node with TORCS (docs/cluster.md).
    """
    from torcs_lab.experiments.progress import RunProgress
    from torcs_lab.experiments.storage import StorageError, parse_storage

    again = f"torcs-lab run {experiment} --resume"
    if experiments != Path("experiments.toml"):
        again += f" --experiments {experiments}"
    if executor == "ray":
        _check_request(seeds, steps, workers, device, db)
        try:  # the experiment and its runs, before Ray is started
            load_experiments_file(experiments).get(experiment).runs(
                variants=variant or None, seeds=parse_seeds(seeds), steps=steps)
        except (KeyError, ValueError) as e:
            raise fail(str(e).strip("'\"")) from e
        ray_req = _RayRequest(ray_address, run_cpus, run_gpus, storage, ray_dashboard, db,
                              workers=workers)
        try:
            engine, res = _queue(experiment, variant, seeds, steps, resume, experiments, db,
                                 workers=workers, device=device, reuse=reuse)
            if not res.todo:
                console.print("nothing to do: every run is done")
                return
            again += " --executor ray" + (f" --ray-address {ray_address}" if ray_address
                                           else "")
            raise typer.Exit(_train_on_ray(engine, db, res.todo, ray_req, trainer, device,
                                           again))
        finally:
            ray_req.close()
    try:
        st = parse_storage(storage)
    except StorageError as e:
        raise fail(str(e)) from None
    from torcs_lab.experiments.runner import run_runs

    engine, res = _queue(experiment, variant, seeds, steps, resume, experiments, db,
                         workers=workers, device=device, reuse=reuse)
    todo = res.todo
    if not todo:
        console.print("nothing to do: every run is done")
        return
    k = workers or min(len(todo), os.cpu_count() or 1)
    console.print(f"training {len(todo)} run(s) with {k} worker(s); results in "
                  f"{shown_db_url(db)}", highlight=False)
    with RunProgress(err, names=_names(engine)) as prog:
        finished = run_runs(
            db_url(db), todo, workers=k, trainer_spec=trainer, device=device, sink=prog.sink,
            storage=st,
        )
    raise typer.Exit(_print_finished(finished, again))


def _check_request(seeds: str | None, steps: int | None, workers: int | None,
                   device: str | None, db: str | None) -> None:
    from torcs_lab.db.errors import DatabaseError
    from torcs_lab.experiments.requests import RunRequestError, check_run_request

    try:
        check_run_request(workers=workers, seeds=parse_seeds(seeds), steps=steps,
                          device=device, db_url=db)
    except (RunRequestError, DatabaseError) as e:
        raise fail(str(e)) from None


def _train_on_ray(engine: Any, db: str | None, todo: list[int] | None, req: _RayRequest,
                  trainer: str | None, device: str | None, again: str | None, *,
                  experiment: str | None = None, wait: bool = False,
                  max_runs: int | None = None, stale_after: float | None = None) -> int:
    from torcs_lab.experiments.progress import RunProgress
    from torcs_lab.experiments.ray_executor import execute_on_ray

    o = req.options
    what = f"{len(todo)} run(s)" if todo is not None else "the queue"
    console.print(f"training {what} on Ray, {o.run_cpus:g} CPU(s)"
                  + (f" and {o.run_gpus:g} GPU(s)" if o.run_gpus else "") + " per run"
                  + (f", at most {o.max_in_flight} at once" if o.max_in_flight else "")
                  + f"; results in {shown_db_url(db)}", highlight=False)
    with RunProgress(err, names=_names(engine)) as prog:
        rep = execute_on_ray(db_url(db), todo, options=o, experiment=experiment, wait=wait,
                             trainer_spec=trainer, device=device, sink=prog.sink,
                             max_runs=max_runs, stale_after_s=stale_after)
    if todo is None and not rep.finished:
        console.print("the queue is empty")
    return _print_finished(rep.finished, again)


def queue_cmd(
    experiment: str = typer.Argument(..., metavar="EXPERIMENT", help=EXPERIMENT_HELP),
    variant: list[str] = typer.Option(
        None, "--variant", "-v", metavar="VARIANT", help="Only this variant (repeat for several)."
    ),
    seeds: str = typer.Option(None, "--seeds", metavar="SEEDS", help="Seeds, e.g. 0,1,2."),
    steps: int = typer.Option(None, "--steps", min=1, help="Override every run's step budget."),
    resume: bool = typer.Option(
        False, "--resume", help="Re-queued runs continue from their checkpoint."
    ),
    reuse: bool = typer.Option(
        True, "--reuse/--no-reuse",
        help="A run whose config is already done in another experiment is recorded as a "
        "copy of that run instead of being queued.",
    ),
    experiments: Path = experiments_option(),
    db: str = db_option(),
) -> None:
    """Only queue the runs of EXPERIMENT (train them with `torcs-lab worker`, on any machine
    sharing the database)."""
    _queue(experiment, variant, seeds, steps, resume, experiments, db, reuse=reuse)


def worker_cmd(
    experiment: str = typer.Option(
        None, "--experiment", "-e", metavar="NAME", help="Only claim runs of this experiment."
    ),
    wait: bool = typer.Option(
        False,
        "--wait",
        help="Keep polling for new runs instead of exiting when the queue is empty.",
    ),
    max_runs: int = typer.Option(None, "--max-runs", min=1, help="Exit after this many runs."),
    stale_after: float = typer.Option(
        None,
        "--stale-after",
        min=0.0,
        help="Seconds without a heartbeat after which a running run counts as dead "
        "and is re-queued (default 120, $TORCS_LAB_STALE_S).",
    ),
    max_attempts: int = typer.Option(
        3,
        "--max-attempts",
        min=1,
        help="A dead worker's run is marked failed after this many claims.",
    ),
    device: Device | None = device_option(None, "Torch device (default: each run's config)."),
    executor: Executor = executor_option(),
    ray_address: str = ray_address_option(),
    run_cpus: float = run_cpus_option(),
    run_gpus: float = run_gpus_option(),
    storage: str = storage_option(),
    ray_dashboard: bool = ray_dashboard_option(),
    db: str = db_option(),
    trainer: str = trainer_option(),
) -> None:
    """Drain the queue: claim queued runs one at a time and train them.

    Start several (also on several machines sharing a PostgreSQL URL); a claim is atomic,
    so no two workers ever train the same run. Ctrl-C cancels the current run cleanly.
    With `--executor ray` this one command trains every queued run as a Ray task, as many
    at once as the cluster has room for (docs/cluster.md).
    """
    from torcs_lab.experiments.progress import RunProgress
    from torcs_lab.experiments.runner import run_worker
    from torcs_lab.experiments.storage import StorageError, parse_storage

    if executor == "ray":
        _check_request(None, None, None, device, db)
        ray_req = _RayRequest(ray_address, run_cpus, run_gpus, storage, ray_dashboard, db,
                              max_attempts=max_attempts)
        try:
            engine = open_db(db)
            raise typer.Exit(_train_on_ray(engine, db, None, ray_req, trainer, device, None,
                                           experiment=experiment, wait=wait,
                                           max_runs=max_runs, stale_after=stale_after))
        finally:
            ray_req.close()
    try:
        st = parse_storage(storage)
    except StorageError as e:
        raise fail(str(e)) from None
    engine = open_db(db)
    with RunProgress(err, names=_names(engine)) as prog:
        summary = run_worker(
            db_url(db),
            experiment=experiment,
            trainer_spec=trainer,
            device=device,
            wait=wait,
            stale_after_s=stale_after,
            max_attempts=max_attempts,
            max_runs=max_runs,
            sink=prog.sink,
            storage=st,
        )
    if not summary.finished:
        console.print("the queue is empty")
    raise typer.Exit(_print_finished(summary.finished))


def cancel_cmd(run: str = run_argument(), db: str = db_option()) -> None:
    """Cancel a run: a queued one at once; a running one stops at its worker's next
    heartbeat (it checkpoints; episodes are kept)."""
    from torcs_lab.experiments.queue import cancel_run

    rid = run_id(run)
    try:
        what = cancel_run(open_db(db), rid)
    except LookupError as e:
        raise fail(str(e)) from e
    console.print(f"run{rid}: {what}")


def extend_cmd(
    runs: list[str] = typer.Argument(..., metavar="RUN...", help="Finished runs, e.g. run12."),
    steps: int = typer.Option(..., "--steps", min=2, help="The new step budget (more than "
                              "the run's)."),
    db: str = db_option(),
) -> None:
    """Continue finished runs to a larger step budget, each as a new run: the old config at
    the new budget, the old run's episodes and evaluations, and its checkpoints (replay
    included), queued to resume where the old run ended. The old run stays as it was.

    Train the new runs with `torcs-lab worker`, or `torcs-lab run EXPERIMENT --steps N`
    (the same config: it trains them instead of starting over). The one difference from a
    fresh run of N steps: the old run cut its last episode at its end.
    """
    from torcs_lab.db import RunNotFoundError
    from torcs_lab.experiments.extend import ExtendError, extend_run

    engine = open_db(db)
    failed = 0
    for ref in runs:
        try:
            ext = extend_run(engine, ref, steps)
        except (ExtendError, RunNotFoundError) as e:
            fail(str(e))  # printed; the other runs are extended all the same
            failed += 1
            continue
        what = ("queued to resume: train it with `torcs-lab worker`" if ext.made
                else f"already there ({ext.status})")
        console.print(f"run{ext.run_id}: run{ext.source_id} from step {ext.from_step:,} to "
                      f"{ext.steps:,}, {what}", highlight=False)
    if failed:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("run")(run_cmd)
    app.command("queue")(queue_cmd)
    app.command("worker")(worker_cmd)
    app.command("extend")(extend_cmd)
    app.command("cancel")(cancel_cmd)
