"""What ``show`` and ``compare`` print for a run, read from the runs row and a few small
SQL queries: the cost does not grow with the run's episodes (nor with anyone else's).

Imports neither pandas nor plotnine, nor SQLAlchemy when handed a
``torcs_lab.db.direct.DirectReader``, so ``show`` starts at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from torcs_lab.common.summaries import SMOOTHING_EPISODES
from torcs_lab.db.direct import reads_of
from torcs_lab.db.runinfo import RunInfo

SPARK = "▁▂▃▄▅▆▇█"
SPARK_WIDTH = 60


def _buckets(values: list[float], width: int) -> list[float]:
    """Means of ``width`` consecutive groups, the first ``len % width`` one longer (as
    ``numpy.array_split`` and ``db.returns_downsampled`` group them)."""
    n = len(values)
    if n <= width:
        return list(values)
    q, r = divmod(n, width)
    out, i = [], 0
    for k in range(width):
        size = q + 1 if k < r else q
        out.append(sum(values[i:i + size]) / size)
        i += size
    return out


def sparkline(values: list[float], width: int = SPARK_WIDTH) -> str:
    """Unicode sparkline of ``values`` (averaged into at most ``width`` buckets)."""
    v = _buckets([float(x) for x in values if x == x and abs(x) != float("inf")], width)
    if not v:
        return ""
    lo, hi = min(v), max(v)
    if hi - lo < 1e-12:
        return SPARK[3] * len(v)
    return "".join(SPARK[int(round((x - lo) / (hi - lo) * (len(SPARK) - 1)))] for x in v)


@dataclass
class RunSummary:
    """What ``show`` and ``compare`` print for one run."""

    info: RunInfo
    episodes: int
    steps: int
    final_return: float | None
    best_return: float | None
    smoothed_return: float | None  # mean return of the last ``last_n`` episodes
    last_n: int
    steps_to_threshold: int | None
    threshold: float | None
    wall_s: float
    best_laps: dict[str, float] = field(default_factory=dict)  # track -> best lap s
    baseline_ratio: dict[str, tuple[str, float]] = field(default_factory=dict)
    returns: list[float] = field(default_factory=list)  # downsampled to SPARK_WIDTH


def summarize_run(
    db: Any,
    ref: str | int,
    *,
    last_n: int = SMOOTHING_EPISODES,
    threshold: float | None = None,
    window: int = SMOOTHING_EPISODES,
) -> RunSummary:
    """The summary of run ``ref`` in ``db`` (an engine, or a ``DirectReader``;
    ``last_n``: episodes of the smoothed return; the threshold is reached when the
    rolling mean over ``window`` episodes gets there)."""
    reads = reads_of(db)
    info = reads.get_run(ref)
    if info.n_episodes == 0:
        return RunSummary(info, 0, info.steps_done, None, None, None, last_n, None,
                          threshold, 0.0)
    smoothed = info.smoothed_return if last_n == SMOOTHING_EPISODES else \
        reads.mean_of_last(info.id, last_n)
    reach = None
    if threshold is not None:  # (compare only, on an engine: its window function)
        from torcs_lab.db.episodes import steps_to_threshold

        reach = steps_to_threshold(db, info.id, threshold, window)
    laps = reads.best_laps(info.id)
    ratios: dict[str, tuple[str, float]] = {}
    for track, lap in laps.items():
        base = reads.best_baseline_lap(track, info.config_data.get("car") or info.config.car)
        if base is not None and base[1] > 0:
            ratios[track] = (base[0], lap / base[1])
    return RunSummary(
        info=info,
        episodes=info.n_episodes,
        steps=max(info.episode_steps, info.steps_done),
        final_return=info.last_return,
        best_return=info.best_return,
        smoothed_return=smoothed,
        last_n=last_n,
        steps_to_threshold=reach,
        threshold=threshold,
        wall_s=info.episode_wall_s,
        best_laps=laps,
        baseline_ratio=ratios,
        returns=reads.returns_downsampled(info.id, SPARK_WIDTH),
    )
