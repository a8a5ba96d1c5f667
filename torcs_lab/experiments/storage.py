"""Where a run's checkpoints live: a folder, or an object store every node reaches.

``--storage PATH_OR_URI`` (``parse_storage``):

- a path (the default: ``runs/`` next to a SQLite file, else ``results/runs``; or a
  folder every node mounts, NFS and the like): the trainer writes its checkpoints into
  ``PATH/run<ID>-<UID12>/`` in place, as it always has (``folders.prepare_start``);
- a URI (``s3://bucket/prefix``, ``gs://...``, ``hdfs://...``, ``abfs://...``, or
  ``file:///mnt/shared/x``: any filesystem ``pyarrow.fs`` opens): the trainer writes into
  a scratch folder on the node that trains the run, and every new checkpoint is copied to
  ``URI/run<ID>-<UID12>/`` as a numbered snapshot (``snapshots/000007/``) followed by a
  ``CURRENT`` file naming it; the two newest snapshots are kept. A crash in the middle
  of an upload leaves ``CURRENT`` naming the last complete snapshot. A resume, on any
  node, downloads the snapshot ``CURRENT`` names (and the one before it as the
  ``previous`` checkpoint the trainer falls back to when ``latest`` is damaged).

Either way the run's ``checkpoint_dir`` records where its checkpoints are (a path or a
URI), so a resume finds them whatever ``--storage`` says then.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select, update

from torcs_lab.db.models import Run, new_run_uid
from torcs_lab.experiments.context import DbRunContext
from torcs_lab.experiments.folders import (
    OWNER_FILE,
    CheckpointFolderError,
    forget_training,
    prepare_start,
    run_folder_name,
    write_owner_file,
)
from torcs_lab.paths import cache_dir

_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
CURRENT = "CURRENT"
SNAPSHOTS = "snapshots"
KEEP_SNAPSHOTS = 2
SYNC_CHECK_S = 1.0  # at most this often the trainer's thread looks for a new checkpoint


class StorageError(ValueError):
    """A ``--storage`` that cannot be used; the message is one line for the user."""


def is_uri(spec: str | None) -> bool:
    return bool(spec) and bool(_URI.match(str(spec)))


@dataclass(frozen=True)
class Storage:
    """``--storage`` parsed: ``root`` (a folder), ``uri`` (an object store), or neither
    (the default folder, ``folders.runs_root``)."""

    root: Path | None = None
    uri: str | None = None

    @property
    def shown(self) -> str:
        return self.uri or (str(self.root) if self.root else "the default folder")

    def location(self, run_id: int, uid: str) -> str | None:
        """The run's checkpoint location under this storage (None: the default folder)."""
        name = run_folder_name(run_id, uid)
        if self.uri:
            return self.uri.rstrip("/") + "/" + name
        return str(self.root / name) if self.root else None


def parse_storage(spec: str | None, *, check: bool = True) -> Storage:
    """``--storage`` as given (None: the default). ``check``: the folder can be made and
    written / the object store answers, before anything is queued."""
    if not spec:
        return Storage()
    if is_uri(spec):
        st = Storage(uri=str(spec).rstrip("/"))
        if check:
            fs, base = _open_uri(st.uri or "")
            try:
                fs.create_dir(base, recursive=True)
                probe = f"{base}/.torcs-lab-probe-{uuid.uuid4().hex[:8]}"
                with fs.open_output_stream(probe) as f:
                    f.write(b"ok")
                fs.delete_file(probe)
            except Exception as e:  # noqa: BLE001 - pyarrow raises OSError and friends
                raise StorageError(f"--storage {spec}: cannot write there: "
                                   f"{str(e).splitlines()[0] if str(e) else type(e).__name__}"
                                   ) from None
        return st
    root = Path(spec).expanduser().resolve()
    if check:
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StorageError(f"--storage {spec}: cannot make the folder: {e}") from None
        if not os.access(root, os.W_OK):
            raise StorageError(f"--storage {spec}: the folder {root} is not writable")
    return Storage(root=root)


def _open_uri(uri: str) -> tuple[Any, str]:
    import pyarrow.fs as pafs

    try:
        fs, path = pafs.FileSystem.from_uri(uri)
    except Exception as e:  # noqa: BLE001 - ArrowInvalid, OSError, ...
        raise StorageError(
            f"--storage {uri}: not a storage URI pyarrow.fs can open ({e}); use a folder, "
            "or s3://, gs://, hdfs://, abfs://, file:// URIs") from None
    return fs, path.rstrip("/")


# --------------------------------------------------------------------------- snapshots


def _signature(folder: Path) -> dict[str, tuple[int, int]]:
    """name -> (size, mtime) of the files a snapshot holds: all but ``previous.*`` (the
    snapshot before is the previous checkpoint) and temporary files (``.name.tmp``)."""
    out: dict[str, tuple[int, int]] = {}
    with contextlib.suppress(OSError):
        for p in folder.iterdir():
            if p.name.startswith(".") or p.name.startswith("previous.") or not p.is_file():
                continue
            st = p.stat()
            out[p.name] = (st.st_size, st.st_mtime_ns)
    return out


class RemoteFolder:
    """One run's checkpoints in an object store: numbered snapshots plus ``CURRENT``."""

    def __init__(self, uri: str):
        self.uri = uri.rstrip("/")
        self.fs, self.base = _open_uri(self.uri)
        self._sent: dict[str, tuple[int, int]] = {}  # what the newest snapshot holds
        self._seq: int | None = None

    def _snap(self, seq: int) -> str:
        return f"{self.base}/{SNAPSHOTS}/{seq:06d}"

    def _read(self, path: str) -> bytes | None:
        import pyarrow.fs as pafs

        if self.fs.get_file_info(path).type != pafs.FileType.File:
            return None
        with self.fs.open_input_stream(path) as f:
            return f.read()

    def current(self) -> int | None:
        raw = self._read(f"{self.base}/{CURRENT}")
        try:
            return int(raw.decode().strip()) if raw else None
        except ValueError:
            return None

    def _files(self, seq: int) -> list[str]:
        import pyarrow.fs as pafs

        sel = pafs.FileSelector(self._snap(seq), allow_not_found=True)
        return [i.base_name for i in self.fs.get_file_info(sel) if i.type == pafs.FileType.File]

    def owner(self) -> dict[str, Any] | None:
        seq = self.current()
        raw = self._read(f"{self._snap(seq)}/{OWNER_FILE}") if seq is not None else None
        try:
            data = json.loads(raw) if raw else None
        except ValueError:
            return None
        return data if isinstance(data, dict) else None

    def download(self, local: Path) -> int | None:
        """The ``CURRENT`` snapshot into ``local`` (emptied first); the snapshot before it
        becomes ``previous.*``. Returns the snapshot number (None: no checkpoint yet)."""
        if local.exists():
            shutil.rmtree(local)
        local.mkdir(parents=True)
        seq = self.current()
        if seq is None:
            return None
        for name in self._files(seq):
            self._get(f"{self._snap(seq)}/{name}", local / name)
        if seq > 0:
            for name in self._files(seq - 1):
                if name.startswith("latest."):
                    self._get(f"{self._snap(seq - 1)}/{name}",
                              local / name.replace("latest.", "previous.", 1))
        self._seq, self._sent = seq, _signature(local)
        return seq

    def _get(self, src: str, dst: Path) -> None:
        tmp = dst.with_name(f".{dst.name}.download")
        with self.fs.open_input_stream(src) as f, open(tmp, "wb") as out:
            shutil.copyfileobj(f, out, 1 << 20)
        os.replace(tmp, dst)

    def changed(self, local: Path) -> bool:
        return _signature(local) != self._sent

    def upload(self, local: Path) -> int:
        """A new snapshot of ``local``, then ``CURRENT`` names it; older ones beyond
        ``KEEP_SNAPSHOTS`` are deleted. Files unchanged since the last snapshot are
        copied inside the store."""
        sig = _signature(local)
        last = self._seq if self._seq is not None else self.current()
        seq = 0 if last is None else last + 1
        dst = self._snap(seq)
        self.fs.create_dir(dst, recursive=True)
        for name, s in sorted(sig.items()):
            if last is not None and self._sent.get(name) == s:
                self.fs.copy_file(f"{self._snap(last)}/{name}", f"{dst}/{name}")
                continue
            with open(local / name, "rb") as f, self.fs.open_output_stream(f"{dst}/{name}") as out:
                shutil.copyfileobj(f, out, 1 << 20)
        tmp = f"{self.base}/.{CURRENT}.{uuid.uuid4().hex[:8]}"
        with self.fs.open_output_stream(tmp) as out:
            out.write(f"{seq}\n".encode())
        self.fs.move(tmp, f"{self.base}/{CURRENT}")
        for old in range(seq - KEEP_SNAPSHOTS, -1, -1):
            try:
                self.fs.delete_dir(self._snap(old))
            except Exception:  # noqa: BLE001 - already gone: the older ones are too
                break
        self._seq, self._sent = seq, sig
        return seq

    def delete(self) -> None:
        import pyarrow.fs as pafs

        if self.fs.get_file_info(self.base).type == pafs.FileType.Directory:
            self.fs.delete_dir(self.base)
        self._seq, self._sent = None, {}


# --------------------------------------------------------------------------- a run's start


def scratch_dir(run_id: int, uid: str, worker_id: str) -> Path:
    """Where a run whose checkpoints are in an object store is trained on this node."""
    tag = worker_id.replace(":", "_").replace("/", "_")[-40:]
    return cache_dir() / "scratch" / f"{run_folder_name(run_id, uid)}-{tag}"


@dataclass
class Prepared:
    """A run's checkpoint folder for the trainer, and the object store it mirrors."""

    checkpoint_dir: Path
    remote: RemoteFolder | None = None


def prepare_run_storage(engine: Engine, run_id: int, resume: bool, storage: Storage,
                        worker_id: str) -> Prepared:
    """Before training (any executor): the run's checkpoint folder. A resume uses where the
    run's checkpoints are recorded (a folder or a URI); a start from scratch goes to
    ``storage`` and drops what an earlier attempt left (episodes, periodic evaluations,
    checkpoints), as ``folders.prepare_start`` does for folders."""
    with engine.connect() as conn:
        recorded, uid = conn.execute(
            select(Run.checkpoint_dir, Run.uid).where(Run.id == run_id)).one()
    if not uid:
        uid = new_run_uid()
        with engine.begin() as conn:
            conn.execute(update(Run).where(Run.id == run_id).values(uid=uid))
    if resume and recorded:  # where its checkpoints are, whatever --storage says now
        uri = recorded if is_uri(recorded) else None
    else:
        uri = storage.location(run_id, uid) if storage.uri else None
    if uri is None:
        return Prepared(prepare_start(engine, run_id, resume, root=storage.root))
    remote = RemoteFolder(uri)
    owner = remote.owner()
    if owner is not None and owner.get("run_uid") not in (None, uid):
        raise CheckpointFolderError(
            f"checkpoint folder {uri} belongs to another run ({owner.get('run')} of "
            f"{owner.get('database')}): not touching it")
    with engine.begin() as conn:
        conn.execute(update(Run).where(Run.id == run_id).values(checkpoint_dir=uri))
        if not resume:
            forget_training(conn, run_id)
    local = scratch_dir(run_id, uid, worker_id)
    if resume:
        remote.download(local)
    else:
        remote.delete()
        if local.exists():
            shutil.rmtree(local)
        local.mkdir(parents=True)
    write_owner_file(local, run_id, uid, engine)
    return Prepared(local, remote)


class MirroredRunContext(DbRunContext):
    """A ``DbRunContext`` whose checkpoint folder is a scratch copy of an object store
    folder: a new checkpoint is uploaded from the trainer's own thread (between its
    writes, so never half written) at its next heartbeat or episode, and at the end."""

    remote: RemoteFolder | None = None
    _last_sync = 0.0
    _sync_failed = False

    def _sync(self, force: bool = False) -> bool:
        """Upload a new checkpoint if there is one; False if the upload failed (warned
        once; tried again at the next chance)."""
        if self.remote is None or self.lost:
            return True
        now = time.monotonic()
        if not force and now - self._last_sync < SYNC_CHECK_S:
            return True
        self._last_sync = now
        try:
            if self.remote.changed(self.checkpoint_dir):
                self.remote.upload(self.checkpoint_dir)
        except Exception as e:  # noqa: BLE001 - a network blip must not fail the run
            if not self._sync_failed:
                self.warn(f"cannot upload the checkpoint to {self.remote.uri} "
                          f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                          "trying again at the next episode")
            self._sync_failed = True
            return False
        self._sync_failed = False
        return True

    def record_episode(self, episode: Any) -> None:
        super().record_episode(episode)
        self._sync(force=True)

    def heartbeat(self) -> None:
        super().heartbeat()
        self._sync()

    def close(self) -> None:
        super().close()
        if self.remote is None:
            return
        if self._sync(force=True):
            shutil.rmtree(self.checkpoint_dir, ignore_errors=True)
        else:
            self.warn(f"the last checkpoint is only in {self.checkpoint_dir} on this node")
