"""How results are summarised, the same way in every command and figure."""

from __future__ import annotations

from collections.abc import Sequence

SMOOTHING_EPISODES = 20
"""The smoothed return of a run is the mean return of its last this many episodes: in the
progress bar, ``runs``, ``show``, ``compare``, the figures' rolling mean, the claims and the
choice of the ``best`` checkpoint."""


def evaluation_score(laps: Sequence[int], distances_m: Sequence[float]) -> tuple[int, float]:
    """How well one evaluation drove a set of tracks: (tracks lapped, mean metres before
    first leaving the road), compared as a tuple (more is better). The trainer keeps the
    ``eval-best`` checkpoint by its score on the training tracks, and ``scorecard --pick
    train-best`` picks each seed's agent by the same score: chosen on the training tracks
    only, so its held-out results stay a test."""
    n = len(distances_m)
    return (sum(1 for x in laps if x >= 1), sum(distances_m) / n if n else 0.0)

def limit_changes(rows: Sequence[tuple[int, float | None]]) -> list[tuple[int, float | None]]:
    """A run's speed limit as it changed: of ``(global_step, km/h)`` rows in episode order,
    the first and each whose limit differs from the row before's (``show`` prints them, and
    the limit each periodic evaluation drove under: the last change before its step)."""
    out: list[tuple[int, float | None]] = []
    for step, limit in rows:
        value = None if limit is None else float(limit)
        if not out or out[-1][1] != value:
            out.append((int(step), value))
    return out
