"""Runs trained once for several experiments: the same config need not be trained twice.

Experiments often share a variant: the paper's Figure 3 five-tracks run is also Figure 4's
constant-episode run and Figure 5's all-sensors run (same tracks, sensors, episodes,
reward, agent, seed and budget: the same config hash). A planned run whose config is done
in another experiment of the same database is recorded as done in its own experiment,
with the episodes and evaluations of the run that trained it copied over and a note
naming that run. The trainer is deterministic on one machine, so training it again would
give the same episodes; the copy says where they came from. ``run``/``queue --no-reuse``
train it again instead.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import Engine, insert, select
from sqlalchemy.orm import Session

from torcs_lab.db import refresh_run_stats
from torcs_lab.db.models import Episode, Evaluation, Experiment, Run
from torcs_lab.db.runinfo import utcnow
from torcs_lab.experiments.loader import PlannedRun

_EPISODE_COLUMNS = [c.name for c in Episode.__table__.columns if c.name not in ("id", "run_id")]
_EVALUATION_COLUMNS = [c.name for c in Evaluation.__table__.columns
                       if c.name not in ("id", "run_id")]


@dataclass(frozen=True)
class Copied:
    run_id: int  # the new run, done
    source_id: int  # the run that trained this config
    note: str


def copy_identical_runs(engine: Engine, planned: list[PlannedRun],
                        descriptions: dict[str, str] | None = None) -> list[Copied]:
    """Record each of ``planned`` that has no run of its own yet but whose config is done
    in another experiment, as a done copy of that run (episodes and evaluations)."""
    from torcs_lab.experiments.queue import ensure_experiment

    out: list[Copied] = []
    with Session(engine, expire_on_commit=False) as s, s.begin():
        for p in planned:
            h = p.config.config_hash()
            own = s.scalar(select(Run.id).join(Experiment).where(
                Experiment.name == p.experiment, Run.variant == p.variant, Run.seed == p.seed,
                Run.config_hash == h).limit(1))
            if own is not None:
                continue  # queued, running, done or failed here: the queue decides
            src = s.execute(select(Run, Experiment.name).join(Experiment).where(
                Run.config_hash == h, Run.status == "done", Experiment.name != p.experiment)
                .order_by(Run.id).limit(1)).first()
            if src is None:
                continue
            source, source_exp = src
            exp = ensure_experiment(s, p.experiment, (descriptions or {}).get(p.experiment, ""))
            note = (f"same config as {source.name} ({source_exp}/{source.variant}, seed "
                    f"{source.seed}): trained once; its episodes and evaluations are copied")
            if p.note:
                note = f"{p.note}; {note}"
            run = Run(experiment_id=exp.id, variant=p.variant, seed=p.seed, status="done",
                      config=p.config.model_dump(mode="json"), config_hash=h,
                      steps=p.config.steps, note=note, created=utcnow(),
                      started=source.started, finished=source.finished, attempts=0,
                      resume=False, cancel_requested=False, steps_done=source.steps_done,
                      host=source.host, git_commit=source.git_commit,
                      git_dirty=source.git_dirty, package_versions=source.package_versions,
                      checkpoint_dir=None)
            s.add(run)
            s.flush()
            for table, cols in ((Episode.__table__, _EPISODE_COLUMNS),
                                (Evaluation.__table__, _EVALUATION_COLUMNS)):
                rows = select(run.id, *[table.c[c] for c in cols]).where(
                    table.c.run_id == source.id).order_by(table.c.id)
                s.execute(insert(table).from_select(["run_id", *cols], rows))
            refresh_run_stats(s, run.id)
            out.append(Copied(run.id, source.id, note))
    return out
