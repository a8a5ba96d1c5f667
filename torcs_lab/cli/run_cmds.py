"""``torcs-lab run``, ``queue``, ``worker`` and ``cancel``: putting runs in the queue and
training them.

Runs are named as ``runs`` prints them (``run12``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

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
)

EXPERIMENT_HELP = "Experiment name in the experiments file."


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
    experiments: Path = experiments_option(),
    db: str = db_option(),
    trainer: str = trainer_option(),
) -> None:
    """Queue the runs of EXPERIMENT that are not done yet and train them now.

    A run already done with the same experiment, variant, seed and config hash is skipped.
    Ctrl-C stops cleanly: the runs in progress checkpoint and are marked cancelled; every
    episode recorded so far is kept (`--resume` continues them later).
    """
    from torcs_lab.experiments.progress import RunProgress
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
            db_url(db), todo, workers=k, trainer_spec=trainer, device=device, sink=prog.sink
        )
    again = f"torcs-lab run {experiment} --resume"
    if experiments != Path("experiments.toml"):
        again += f" --experiments {experiments}"
    raise typer.Exit(_print_finished(finished, again))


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
    db: str = db_option(),
    trainer: str = trainer_option(),
) -> None:
    """Drain the queue: claim queued runs one at a time and train them.

    Start several (also on several machines sharing a PostgreSQL URL); a claim is atomic,
    so no two workers ever train the same run. Ctrl-C cancels the current run cleanly.
    """
    from torcs_lab.experiments.progress import RunProgress
    from torcs_lab.experiments.runner import run_worker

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


def register(app: typer.Typer) -> None:
    app.command("run")(run_cmd)
    app.command("queue")(queue_cmd)
    app.command("worker")(worker_cmd)
    app.command("cancel")(cancel_cmd)
