"""Extending a finished run to a larger step budget (``torcs-lab extend``).

A run of ``steps`` S that is done continues to S' > S as a new run: its config is the old
one at the new budget (``RunConfig.scaled_to``: the config a fresh run of S' steps has),
its history (episodes, periodic evaluations; not a recorded evaluation lap's telemetry,
which ``lap`` can record again from the checkpoint) is copied from the old run, its checkpoint
folder starts with copies of the old run's checkpoints (``latest`` with the replay
buffer, ``best``, ``eval-best``), rewritten to name the new run, and it is queued to
resume from step S. The old run stays as it was.

What differs from a fresh run of S' steps: the old run cut its last episode at step S
(``run_end``; the episode's last n-1 rows of n-step returns were dropped with it), where
the fresh run would have driven it on, and its evaluations before S are at the old run's
marks (``eval_every`` scales with the budget). Everything else a checkpoint holds (agent,
optimiser, replay, noise and track RNG states, the best evaluation so far) goes on as it
was, so the extension is a run of S' steps with one episode cut at S. Its ``note`` says
which run and step it continues.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, delete, insert, literal, select
from sqlalchemy.orm import Session

from torcs_lab.db import get_run
from torcs_lab.db.episodes import refresh_run_stats
from torcs_lab.db.models import Episode, Evaluation, Run, new_run_uid
from torcs_lab.experiments.folders import run_folder_name, runs_root, write_owner_file
from torcs_lab.training import checkpoints as ckpt

_EPISODE_COLUMNS = [c.name for c in Episode.__table__.columns if c.name not in ("id", "run_id")]
_EVALUATION_COLUMNS = [c.name for c in Evaluation.__table__.columns
                       if c.name not in ("id", "run_id")]
_COPIED = (ckpt.LATEST, ckpt.BEST, ckpt.EVAL_BEST)  # (previous: nothing to fall back to)


class ExtendError(ValueError):
    """The run cannot be extended; the message says why, in one line."""


@dataclass(frozen=True)
class Extension:
    """What ``extend_run`` did: ``run_id`` is the new run (or the one already there)."""

    run_id: int
    source_id: int
    from_step: int
    steps: int
    status: str  # the run's status: "queued" when made (or a failed or cancelled one made
    # again), else that of the run with this config that was there ("done", "running", ...)
    made: bool = True


def extension_note(source: str, step: int) -> str:
    return f"extends {source} from step {step:,}"


def extend_run(engine: Engine, ref: str | int, steps: int) -> Extension:
    """Queue ``ref`` (a done run) continued to ``steps`` as a new run (module docstring).

    A run of the same experiment, variant, seed and config at ``steps`` that is done,
    queued or running is returned as it is; a failed or cancelled one is prepared again.
    """
    src = get_run(engine, ref)
    with Session(engine) as s:
        src_uid = s.scalar(select(Run.uid).where(Run.id == src.id))
    if src.status != "done":
        raise ExtendError(f"{src.name} is {src.status}: only a finished run can be extended "
                          "(resume an unfinished one with `torcs-lab run ... --resume`)")
    if steps <= src.steps:
        raise ExtendError(f"--steps {steps:,}: {src.name} already has {src.steps:,} steps; "
                          "give more")
    folder = src.checkpoint_dir
    if folder is None or not folder.is_dir():
        raise ExtendError(f"{src.name}'s checkpoint folder {folder} is not on this machine: "
                          "extend it where its checkpoints are")
    try:
        state = ckpt.load_state(folder, ckpt.LATEST)
        ckpt.check_identity(state, ckpt.state_path(folder, ckpt.LATEST), run_uid=src_uid,
                            config_hash=src.config_hash, run_name=src.name)
        ckpt.verify_agent_file(state, ckpt.agent_path(folder, ckpt.LATEST))
    except ckpt.CheckpointError as e:
        raise ExtendError(f"cannot extend {src.name}: {e}") from None
    if state.global_step != src.steps:
        raise ExtendError(f"{src.name}'s latest checkpoint is at step {state.global_step:,}, "
                          f"not at its end ({src.steps:,}): it cannot be continued from there")
    config = src.config.scaled_to(steps)
    h = config.config_hash()
    with Session(engine, expire_on_commit=False) as s, s.begin():
        source = s.get(Run, src.id)
        assert source is not None
        same = s.scalars(select(Run).where(
            Run.experiment_id == source.experiment_id, Run.variant == src.variant,
            Run.seed == src.seed, Run.config_hash == h).order_by(Run.id)).all()
        live = [r for r in same if r.status in ("done", "queued", "running")]
        if live:
            return Extension(live[0].id, src.id, src.steps, steps, live[0].status, made=False)
        if same:  # an extension (or a fresh run) that failed or was cancelled: again
            run = same[-1]
            s.execute(delete(Episode).where(Episode.run_id == run.id))
            s.execute(delete(Evaluation).where(Evaluation.run_id == run.id))
        else:
            run = Run(experiment_id=source.experiment_id, variant=src.variant, seed=src.seed,
                      config=config.model_dump(mode="json"), config_hash=h, steps=steps,
                      attempts=0, cancel_requested=False, steps_done=0, uid=new_run_uid())
            s.add(run)
        # not claimable until its checkpoints are in place (below)
        run.status, run.error = "cancelled", "extension being prepared"
        run.note = extension_note(src.name, src.steps)
        run.uid = run.uid or new_run_uid()
        s.flush()
        dest = runs_root(engine) / run_folder_name(run.id, run.uid)
        run.checkpoint_dir = str(dest)
        run_id, uid = run.id, run.uid
        s.execute(insert(Episode).from_select(
            ["run_id", *_EPISODE_COLUMNS],
            select(literal(run_id),
                   *[getattr(Episode.__table__.c, c) for c in _EPISODE_COLUMNS])
            .where(Episode.run_id == src.id)))
        s.execute(insert(Evaluation).from_select(
            ["run_id", *_EVALUATION_COLUMNS],
            select(literal(run_id),
                   *[getattr(Evaluation.__table__.c, c) for c in _EVALUATION_COLUMNS])
            .where(Evaluation.run_id == src.id, Evaluation.step.is_not(None))))
        refresh_run_stats(s, run_id)
        run.steps_done = src.steps
    _copy_checkpoints(folder, dest, uid, h, engine, run_id)
    with Session(engine) as s, s.begin():
        run = s.get(Run, run_id)
        assert run is not None
        run.status, run.error, run.resume = "queued", None, True
        run.worker_id, run.finished = None, None
    return Extension(run_id, src.id, src.steps, steps, "queued")


def _copy_checkpoints(src: Path, dest: Path, uid: str, config_hash: str, engine: Engine,
                      run_id: int) -> None:
    """The checkpoints of ``src`` into ``dest`` as the new run's: the agent files as they
    are (their digests still hold), the states naming the new run and config."""
    if dest.exists():
        shutil.rmtree(dest)  # a half-made copy of an earlier try: this run's own folder
    dest.mkdir(parents=True)
    for name in _COPIED:
        try:
            state = ckpt.load_state(src, name)
        except ckpt.CheckpointMissing:
            continue
        pt = ckpt.agent_path(src, name)
        if not pt.is_file():
            continue
        shutil.copy2(pt, ckpt.agent_path(dest, name))
        state.run_uid, state.config_hash, state.finished = uid, config_hash, False
        ckpt.save_state(dest, name, state)
    write_owner_file(dest, run_id, uid, engine)
