"""Checkpoint folders: one per run of one database, never touched by another.

Each run has a random ``uid`` (``runs.uid``, migration 0004) and its folder is
``runs/run<ID>-<UID12>`` (next to a SQLite file; for a shared database on the machine of
the worker training it), with a ``run.json`` saying whose it is. A folder is only ever
deleted by the run that owns it, so two databases in one folder never touch each other's
checkpoints.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from sqlalchemy import Connection, Engine, delete, select, update
from sqlalchemy.orm import Session

from torcs_lab.db.engine import sqlite_path
from torcs_lab.db.episodes import delete_episodes_from
from torcs_lab.db.errors import mask_url
from torcs_lab.db.models import Evaluation, Run, new_run_uid
from torcs_lab.db.runinfo import utcnow
from torcs_lab.paths import results_dir

OWNER_FILE = "run.json"  # torcs_lab.training.checkpoints.OWNER_FILE


def is_local(engine: Engine) -> bool:
    """SQLite: every worker is on this machine, so run folders can be fixed at queue time."""
    return sqlite_path(engine.url) is not None


def runs_root(engine: Engine) -> Path:
    """Where run folders go: ``runs/`` next to a SQLite file, else ``results/runs``."""
    path = sqlite_path(engine.url)
    return (path.parent if path is not None else results_dir()).resolve() / "runs"


def run_folder_name(run_id: int, uid: str) -> str:
    """``run12-3f9a0c1d2e4b``: the run's name (for people) and its uid (unique)."""
    return f"run{run_id}-{uid[:12]}"


class CheckpointFolderError(RuntimeError):
    """A run's checkpoint folder holds another run's files (never deleted)."""


def _owner(path: Path) -> dict[str, object] | None:
    try:
        data = json.loads((path / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_owner_file(path: Path, run_id: int, uid: str, engine: Engine) -> None:
    """``run.json`` in ``path``: whose folder this is (run, uid, database)."""
    if (path / OWNER_FILE).is_file():
        return
    data = {"run": f"run{run_id}", "run_uid": uid, "database": mask_url(engine.url),
            "created": utcnow().isoformat(timespec="seconds")}
    tmp = path / f".{OWNER_FILE}.tmp"
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path / OWNER_FILE)


def forget_training(conn: Connection, run_id: int) -> None:
    """What a run trained so far, gone for a start from scratch: its episodes and its
    periodic evaluations (those of `evaluate`, with no step, are kept)."""
    with Session(bind=conn) as s:
        delete_episodes_from(s, run_id, 0)
        s.execute(delete(Evaluation).where(Evaluation.run_id == run_id,
                                           Evaluation.step.is_not(None)))
        s.flush()


def prepare_start(engine: Engine, run_id: int, resume: bool, root: Path | None = None) -> Path:
    """Before training: the run's checkpoint folder, made and marked as the run's. When not
    resuming (a restart from scratch) drop what an earlier attempt left: its episodes,
    periodic evaluations and checkpoints, but only in a folder that is this run's own
    (a legacy ``runs/run<ID>`` folder may be another database's: it is left alone and the
    run moves to its own folder). ``root``: where the run's own folder goes (``--storage``;
    default ``runs_root``); a resume keeps the folder the run recorded."""
    with engine.begin() as conn:
        cdir, uid = conn.execute(
            select(Run.checkpoint_dir, Run.uid).where(Run.id == run_id)).one()
        if not uid:
            uid = new_run_uid()
            conn.execute(update(Run).where(Run.id == run_id).values(uid=uid))
        own = (root or runs_root(engine)) / run_folder_name(run_id, uid)
        if not cdir:
            cdir = str(own)
        elif not resume:
            cdir = str(own)  # from scratch: always in its own folder
        elif not is_local(engine) and not Path(cdir).is_dir():
            cdir = str(own)  # its checkpoints are on another machine: none here
        conn.execute(update(Run).where(Run.id == run_id).values(checkpoint_dir=cdir))
        if not resume:
            forget_training(conn, run_id)
    path = Path(cdir)
    mine = path.name == run_folder_name(run_id, uid)
    owner = _owner(path) if path.is_dir() else None
    if owner is not None and owner.get("run_uid") not in (None, uid):
        raise CheckpointFolderError(
            f"checkpoint folder {path} belongs to another run ({owner.get('run')} of "
            f"{owner.get('database')}): not touching it")
    if not resume and path.exists():
        if not mine:  # never happens (from scratch means its own folder); be safe anyway
            raise CheckpointFolderError(f"not deleting {path}: it is not run{run_id}'s folder")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    if mine:
        write_owner_file(path, run_id, uid, engine)
    return path


def run_uid(engine: Engine, run_id: int) -> str | None:
    """The run's ``runs.uid`` (None for a run that has none yet)."""
    with engine.connect() as conn:
        return conn.scalar(select(Run.uid).where(Run.id == run_id))
