"""The results database (SQLAlchemy 2 models, Alembic migrations, read/write helpers).

Open it with ``open_engine(url)`` (``--db URL`` / ``$TORCS_LAB_DB`` / results/torcs-lab.db);
the schema is migrated to head on every open.
"""

from torcs_lab.db.api import (
    RunInfo,
    RunNotFoundError,
    get_run,
    list_runs,
    parse_run_ref,
    run_checkpoint_dir,
    run_config,
    run_name,
    session_for,
)
from torcs_lab.db.engine import (
    make_engine,
    open_engine,
    resolve_db_url,
    session_scope,
    sqlite_path,
    upgrade,
)
from torcs_lab.db.episodes import (
    EPISODE_COLUMNS,
    best_laps,
    delete_episodes_from,
    episode_count,
    episodes_frame,
    mean_of_last,
    record_episode,
    refresh_run_stats,
    returns_downsampled,
    steps_to_threshold,
)
from torcs_lab.db.results import (
    BaselineInfo,
    baselines,
    best_baseline_lap,
    delete_evaluations_after,
    evaluations_frame,
    evaluations_of,
    record_baseline,
    record_evaluation,
)

__all__ = [
    "EPISODE_COLUMNS",
    "BaselineInfo",
    "RunInfo",
    "RunNotFoundError",
    "baselines",
    "best_baseline_lap",
    "best_laps",
    "delete_episodes_from",
    "delete_evaluations_after",
    "episode_count",
    "episodes_frame",
    "evaluations_frame",
    "evaluations_of",
    "get_run",
    "list_runs",
    "make_engine",
    "mean_of_last",
    "open_engine",
    "parse_run_ref",
    "record_baseline",
    "record_episode",
    "record_evaluation",
    "refresh_run_stats",
    "resolve_db_url",
    "returns_downsampled",
    "run_checkpoint_dir",
    "run_config",
    "run_name",
    "session_for",
    "session_scope",
    "sqlite_path",
    "steps_to_threshold",
    "upgrade",
]
