"""The speed limit of each training episode (``RunConfig.speed_limit_kmh``).

A number or a schedule gives the limit from the episode's number and first step alone. An
earned limit (``EarnedSpeedLimit``) also depends on how the episodes before it went: the
trainer hands each recorded episode to ``SpeedLimit.after_episode``, which counts it in the
open block of the ``TrainerState`` and judges the block once it is full. The block lives in
the trainer state, so a checkpoint holds it and a resumed run earns the same limits as an
uninterrupted one.
"""

from __future__ import annotations

from torcs_lab.common.config import EarnedSpeedLimit, RunConfig
from torcs_lab.common.records import EpisodeRecord
from torcs_lab.training.checkpoints import TrainerState
from torcs_lab.training.termination import ENV_ERROR, OFF_ROAD, TURNED

CRASHES = frozenset({OFF_ROAD, TURNED})
"""The ends of an episode that count against an earned limit: the car left the road, or
turned across it (a spin)."""


class SpeedLimit:
    """Sets ``state.speed_limit_kmh`` for each training episode of a run with
    ``config.speed_limit_kmh`` (a no-op without one)."""

    def __init__(self, config: RunConfig) -> None:
        self._config = config
        limit = config.speed_limit_kmh
        self.earned = limit if isinstance(limit, EarnedSpeedLimit) else None
        self.limited = limit is not None

    def episode_start(self, state: TrainerState, episode: int, step: int) -> float | None:
        """The limit of the (0-based) ``episode`` starting at ``step``, kept in ``state``."""
        if not self.limited:
            return None
        if self.earned is None:
            state.speed_limit_kmh = self._config.speed_limit_at(episode, step)
        elif state.speed_limit_kmh is None:  # the run's first episode
            state.speed_limit_kmh = self.earned.start
        return state.speed_limit_kmh

    def after_episode(self, state: TrainerState, record: EpisodeRecord) -> None:
        """Count a recorded training episode towards an earned limit's block, and judge the
        block when it holds ``earned.episodes`` episodes."""
        rule = self.earned
        if rule is None or state.speed_limit_kmh is None or record.termination == ENV_ERROR:
            return  # (a simulator failure says nothing of the driver)
        state.limit_block_episodes += 1
        state.limit_block_crashes += int(record.termination in CRASHES)
        state.limit_block_speed_sum += float(record.mean_speed_kmh)
        n = state.limit_block_episodes
        if n < rule.episodes:
            return
        state.speed_limit_kmh = rule.judge(state.speed_limit_kmh, state.limit_block_crashes,
                                           n, state.limit_block_speed_sum / n)
        state.limit_block_episodes = state.limit_block_crashes = 0
        state.limit_block_speed_sum = 0.0
