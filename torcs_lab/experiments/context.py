"""The runner's ``RunContext``: what a trainer sees of the database while it trains a run.

Every episode and evaluation is committed at once, in the same transaction that checks the
worker still holds the run (a worker whose run was taken over writes nothing more); a
heartbeat thread keeps the run alive in the database while the trainer is busy; the stop
flag is set by signals, ``torcs-lab cancel`` (seen at a heartbeat) or a lost claim.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select

from torcs_lab.common.records import EpisodeRecord, EvaluationRecord
from torcs_lab.db import (
    delete_episodes_from,
    delete_evaluations_after,
    record_episode,
    record_evaluation,
)
from torcs_lab.db.engine import session_scope
from torcs_lab.db.models import Run
from torcs_lab.experiments.queue import (
    heartbeat,
    still_owned,
)

Sink = Callable[[dict[str, Any]], None]
"""Receives progress events: {"type": "start"|"progress"|"end", "run": id, ...}."""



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
