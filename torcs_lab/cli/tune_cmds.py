"""``torcs-lab tune``: a Ray Tune sweep over an experiment's run config (its
``[experiments.EXP.tune]`` table), every trial a run in the database."""

from __future__ import annotations

import dataclasses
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
    fmt,
    load_experiments_file,
    open_db,
    shown_db_url,
    trainer_option,
)
from torcs_lab.cli.run_cmds import (
    _check_request,
    _RayRequest,
    ray_address_option,
    ray_dashboard_option,
    storage_option,
)


def tune_cmd(
    experiment: str = typer.Argument(..., metavar="EXPERIMENT",
                                     help="Experiment with a [experiments.EXPERIMENT.tune] "
                                     "table in the experiments file."),
    study: str = typer.Option("default", "--study", metavar="NAME",
                              help="The study's name: its trials are the runs of experiment "
                              "EXPERIMENT.tune-NAME. The same name resumes a stopped study."),
    steps: int = typer.Option(None, "--steps", min=1,
                              help="Every trial's step budget (scaled like `run --steps`)."),
    trials: int = typer.Option(None, "--trials", min=1,
                               help="Override the table's number of trials."),
    restart: bool = typer.Option(False, "--restart",
                                 help="Forget Ray Tune's state of the study and start it "
                                 "again (its trials' runs stay in the database)."),
    device: Device | None = device_option(None, "Torch device (default: the run config's)."),
    ray_address: str = ray_address_option(),
    storage: str = storage_option(),
    ray_dashboard: bool = ray_dashboard_option(),
    out_dir: Path = typer.Option(None, "--out-dir", metavar="DIR",
                                 help="Where the study's figure goes (default results/figures)."),
    experiments: Path = experiments_option(),
    db: str = db_option(),
    trainer: str = trainer_option(),
) -> None:
    """Sweep EXPERIMENT's run config with Ray Tune, as its `tune` table says.

    Search space over any run-config key, number of trials, metric (smoothed return,
    held-out evaluation distance, ...), scheduler (ASHA stops poor trials early) and
    resources per trial are in the experiments file (docs/cluster.md). Every trial is
    recorded as a run of experiment EXPERIMENT.tune-STUDY (`runs`, `show`, `compare`,
    `report --experiment` read them); the best configurations are printed and drawn.
    Ctrl-C stops the study cleanly; the same command resumes it.
    """
    exps = load_experiments_file(experiments)
    try:
        exp = exps.get(experiment)
    except KeyError as e:
        raise fail(str(e).strip("'\"")) from e
    if exp.study is None:
        raise fail(f"{experiments}: experiment {experiment!r} has no tune table: add "
                   f"[experiments.{experiment}.tune] with a search space (docs/cluster.md)")
    spec = exp.study if trials is None else dataclasses.replace(exp.study, trials=trials)
    if not study.replace("-", "").replace("_", "").isalnum():
        raise fail(f"--study {study!r}: use letters, digits, - and _")
    _check_request(None, steps, None, device, db)
    req = _RayRequest(ray_address, spec.cpu, spec.gpu, storage, ray_dashboard, db)
    try:
        from torcs_lab.experiments.ray_executor import absolute_db_url, resolve_storage
        from torcs_lab.experiments.study import study_experiment
        from torcs_lab.experiments.tune import TrialJob, run_study, tune_storage_path

        engine = open_db(db)
        name = study_experiment(experiment, study)
        url = absolute_db_url(db_url(db))
        var = exp.variants[spec.variant]
        base = var.configs.get(spec.seed) or next(iter(var.configs.values()))
        if base.seed != spec.seed:
            base = base.model_validate({**base.model_dump(), "seed": spec.seed})
        job = TrialJob(db_url=url, experiment=experiment, study=study, study_experiment=name,
                       description=f"Ray Tune study {study!r} of {experiment}: "
                       + spec.describe(),
                       base_config=base.model_dump(mode="json"), steps=steps,
                       metric=spec.metric, trainer_spec=trainer, device=device,
                       storage=resolve_storage(req.options.storage, url))
        console.print(f"study {name}: {spec.describe()}; results in {shown_db_url(db)}",
                      highlight=False)
        rep = run_study(job, spec, restart=restart,
                        state_root=tune_storage_path(req.options.storage, url),
                        say=lambda m: err.print(m, highlight=False))
        _print_rows(rep.rows, spec)
        if rep.rows:
            _draw(engine, name, rep.rows, spec.metric, out_dir)
        if rep.interrupted:
            console.print(f"study {name} stopped; `torcs-lab tune {experiment}"
                          + (f" --study {study}" if study != "default" else "")
                          + "` resumes it", highlight=False)
            raise typer.Exit(130)
        if rep.rows and all(r["status"] == "failed" for r in rep.rows):
            raise typer.Exit(1)
    finally:
        req.close()


def _print_rows(rows: list[dict[str, Any]], spec: Any) -> None:
    from rich.table import Table

    if not rows:
        console.print("no trials recorded")
        return
    keys = [d.key for d in spec.space]
    t = Table(title=f"trials, best first ({spec.mode} {spec.metric})")
    for c in ["run", "trial", "status", "steps", *keys, spec.metric]:
        t.add_column(c, justify="right" if c not in ("trial", "status") else "left")
    for r in rows:
        status = "stopped early" if r["early"] else r["status"]
        vals = [_value(r["params"].get(k)) for k in keys]
        t.add_row(f"run{r['run']}", r["trial"], status, f"{r['steps']:,}/{r['budget']:,}",
                  *vals, fmt(r["metric"]))
    console.print(t)
    best = rows[0]
    console.print(f"best: run{best['run']} ({best['trial']}) "
                  + "  ".join(f"{k}={_value(best['params'].get(k))}" for k in keys)
                  + f"  {spec.metric} {fmt(best['metric'])}", highlight=False)


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def _draw(engine: Any, stem: str, rows: list[dict[str, Any]], metric: str,
          out_dir: Path | None) -> None:
    from torcs_lab.plots.study import write_study_figure

    try:
        paths = write_study_figure(engine, stem, rows, metric, out_dir)
    except ValueError as e:
        err.print(f"[yellow]warning:[/yellow] {e}", highlight=False)
        return
    console.print(f"{stem}: " + ", ".join(str(p) for p in paths), highlight=False)


def register(app: typer.Typer) -> None:
    app.command("tune")(tune_cmd)
