"""A ``RunContext`` without a database: for standalone training and ``bench train``.

The experiment runner has the real context (episodes committed to SQLite). This
one keeps the episodes in memory and, when given ``episodes_file``, appends each
as one JSON line; ``stop_after_episodes`` / ``request_stop()`` make
``should_stop()`` return True, which is how tests stop a run half-way.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

from torcs_lab.common.records import EpisodeRecord, EvaluationRecord


@dataclass
class LocalRunContext:
    """A standalone run context (no database); satisfies ``RunContext``."""

    checkpoint_dir: Path
    resume: bool = False
    run_id: int = 0
    run_uid: str = ""
    lost: bool = False
    episodes_file: Path | None = None
    stop_after_episodes: int | None = None
    episodes: list[EpisodeRecord] = field(default_factory=list)
    evaluations: list[EvaluationRecord] = field(default_factory=list)
    last_progress: dict[str, object] = field(default_factory=dict)
    heartbeats: int = 0
    resumed_at: tuple[int, int] | None = None
    _stop: bool = False

    def record_episode(self, episode: EpisodeRecord) -> None:
        self.episodes.append(episode)
        if self.episodes_file is not None:
            with open(self.episodes_file, "a") as f:
                f.write(json.dumps(asdict(episode)) + "\n")
        if self.stop_after_episodes is not None and len(self.episodes) >= \
                self.stop_after_episodes:
            self._stop = True

    def record_evaluations(self, evaluations: list[EvaluationRecord]) -> None:
        self.evaluations.extend(evaluations)

    def resumed(self, next_episode: int, global_step: int) -> None:
        self.episodes = [e for e in self.episodes if e.index < next_episode]
        self.evaluations = [e for e in self.evaluations
                            if e.step is None or e.step <= global_step]
        self.resumed_at = (next_episode, global_step)

    def heartbeat(self) -> None:
        self.heartbeats += 1

    def warn(self, message: str) -> None:
        warnings.warn(message, RuntimeWarning, stacklevel=3)

    def should_stop(self) -> bool:
        return self._stop

    def request_stop(self) -> None:
        self._stop = True

    def progress(self, step: int, total: int, **fields: object) -> None:
        self.last_progress = {"step": step, "total": total, **fields}
