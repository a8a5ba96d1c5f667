"""A run's row as every reader sees it, and run names, without importing SQLAlchemy.

Filled by ``torcs_lab.db.api`` (through the ORM) and by ``torcs_lab.db.direct`` (plain
sqlite3, for the commands that answer at once).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from torcs_lab.common.config import RunConfig


def utcnow() -> datetime:
    """Naive UTC now: what every timestamp column holds (portable across dialects)."""
    return datetime.now(UTC).replace(tzinfo=None)


_RUN_REF = re.compile(r"^(?:run)?(\d+)$", re.IGNORECASE)


class RunNotFoundError(LookupError):
    """A run name/id that is not in the database."""


def run_name(run_id: int) -> str:
    """How the CLI names a run: ``run12``."""
    return f"run{run_id}"


def parse_run_ref(ref: str | int) -> int:
    """``"run12"``, ``"12"`` or ``12`` -> 12; ValueError names what is allowed."""
    if isinstance(ref, int):
        return ref
    m = _RUN_REF.match(ref.strip())
    if not m:
        raise ValueError(f"bad run name {ref!r}: expected a run as the CLI prints it, e.g. run12")
    return int(m.group(1))


@dataclass(frozen=True)
class RunInfo:
    """A run's row, detached from the session."""

    id: int
    name: str
    experiment: str
    variant: str
    seed: int
    status: str
    config_data: dict[str, Any]  # the stored JSON; ``config`` validates it on first use
    config_hash: str
    steps: int
    steps_done: int
    note: str | None
    checkpoint_dir: Path | None
    created: datetime
    started: datetime | None
    finished: datetime | None
    heartbeat: datetime | None
    attempts: int
    worker_id: str | None
    host: str | None
    git_commit: str | None
    git_dirty: bool | None
    error: str | None
    # episode statistics (kept on the runs row by torcs_lab.db.episodes.record_episode)
    n_episodes: int = 0
    episode_steps: int = 0  # the step counter at the end of the last episode
    episode_wall_s: float = 0.0
    last_return: float | None = None
    best_return: float | None = None
    smoothed_return: float | None = None  # mean of the last SMOOTHING_EPISODES

    @cached_property
    def config(self) -> RunConfig:
        """The resolved config the run was (or will be) trained with."""
        from torcs_lab.common.config import RunConfig  # pydantic: only when a config is read

        return RunConfig.model_validate(self.config_data)
