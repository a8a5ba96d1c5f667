"""The results database (SQLAlchemy 2 models, Alembic migrations, read/write helpers).

Open it with ``open_engine(url)`` (``--db URL`` / ``$TORCS_LAB_DB`` / results/torcs-lab.db);
the schema is migrated to head on every open.

The names below are loaded on first use (PEP 562): ``torcs_lab.db.direct`` and
``torcs_lab.db.runinfo`` import without SQLAlchemy, which the commands that answer at
once (``runs``, ``show``) never load on SQLite.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "BaselineInfo": "torcs_lab.db.results",
    "baselines": "torcs_lab.db.results",
    "best_baseline_lap": "torcs_lab.db.results",
    "best_laps": "torcs_lab.db.episodes",
    "delete_episodes_from": "torcs_lab.db.episodes",
    "delete_evaluations_after": "torcs_lab.db.results",
    "EPISODE_COLUMNS": "torcs_lab.db.episodes",
    "episode_count": "torcs_lab.db.episodes",
    "lead_in_steps": "torcs_lab.db.episodes",
    "speed_limits": "torcs_lab.db.episodes",
    "episodes_frame": "torcs_lab.db.episodes",
    "evaluations_frame": "torcs_lab.db.results",
    "evaluations_of": "torcs_lab.db.results",
    "get_run": "torcs_lab.db.api",
    "list_runs": "torcs_lab.db.api",
    "make_engine": "torcs_lab.db.engine",
    "mean_of_last": "torcs_lab.db.episodes",
    "open_engine": "torcs_lab.db.engine",
    "parse_run_ref": "torcs_lab.db.runinfo",
    "record_baseline": "torcs_lab.db.results",
    "record_episode": "torcs_lab.db.episodes",
    "record_evaluation": "torcs_lab.db.results",
    "refresh_run_stats": "torcs_lab.db.episodes",
    "resolve_db_url": "torcs_lab.db.engine",
    "returns_downsampled": "torcs_lab.db.episodes",
    "run_checkpoint_dir": "torcs_lab.db.api",
    "run_config": "torcs_lab.db.api",
    "run_name": "torcs_lab.db.runinfo",
    "RunInfo": "torcs_lab.db.runinfo",
    "RunNotFoundError": "torcs_lab.db.runinfo",
    "session_for": "torcs_lab.db.api",
    "session_scope": "torcs_lab.db.engine",
    "sqlite_path": "torcs_lab.db.engine",
    "steps_to_threshold": "torcs_lab.db.episodes",
    "upgrade": "torcs_lab.db.engine",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'torcs_lab.db' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next lookup does not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
