"""The records and protocols that runner, trainer and database exchange.

The runner (``torcs_lab.experiments.runner``) claims a run, builds a
``RunContext`` and calls ``trainer.train(config, ctx)``. The trainer reports each
finished episode through ``ctx.record_episode`` (the runner commits it to the
database at once, so a crash loses at most the episode in flight), checkpoints
into ``ctx.checkpoint_dir``, and polls ``ctx.should_stop()`` between steps.

The real trainer is ``torcs_lab.training.trainer.DDPGTrainer``; tests of the queue
use a stand-in trainer that fakes episodes (named as such in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, Protocol

if TYPE_CHECKING:  # pragma: no cover - the records need no pydantic at run time
    from torcs_lab.common.config import RunConfig



@dataclass(frozen=True)
class EpisodeRecord:
    """One finished training episode, as stored in the ``episodes`` table."""

    index: int  # 0-based episode number within the run
    global_step: int  # run's step counter at the episode's first step
    track: str
    episode_return: float
    length: int  # control steps
    termination: str  # "time_limit", "turned", "off_road", "no_progress", "race_end", ...
    distance_m: float
    laps: int
    best_lap_s: float | None
    mean_speed_kmh: float
    damage: float
    wall_s: float
    reward_weights: dict[str, float] = field(default_factory=dict)
    # simulator steps of the scripted lead-in before the agent took over (random_start):
    # not in ``length`` or the run's step budget
    lead_in_steps: int = 0
    # the rev limiter the episode drove under (``RunConfig.speed_limit_kmh``); None: none
    speed_limit_kmh: float | None = None


class LeadInSteps(NamedTuple):
    """A run's scripted lead-ins (``random_start``), summed over its episodes."""

    steps: int  # simulator steps driven by the lead-in, outside the run's step budget
    episodes: int  # episodes that started with one
    unknown: int  # episodes recorded before the count was kept (migration 0007)


@dataclass(frozen=True)
class EvaluationRecord:
    """One deterministic evaluation drive, as stored in the ``evaluations`` table."""

    checkpoint: str
    track: str
    laps: int
    distance_before_offroad_m: float
    lap_times_s: list[float]
    offroad_count: int
    damage: float
    step: int | None = None
    """The run's training step when the drive was made (periodic evaluation during
    training, ``eval_every``); None for ``torcs-lab evaluate`` of a saved checkpoint."""

    @property
    def best_lap_s(self) -> float | None:
        return min(self.lap_times_s) if self.lap_times_s else None


class RunContext(Protocol):
    """What the runner gives a trainer for one run."""

    run_id: int
    run_uid: str
    """The run's ``runs.uid`` (recorded in, and checked against, its checkpoints); ``""``
    for a run without a database."""
    checkpoint_dir: Path
    resume: bool
    """True when the run should continue from the latest checkpoint in checkpoint_dir."""
    lost: bool
    """True once another worker took the run over: write no more checkpoints."""

    def record_episode(self, episode: EpisodeRecord) -> None:
        """Commit one finished episode (also beats the heartbeat)."""

    def resumed(self, next_episode: int, global_step: int) -> None:
        """Call once after loading a checkpoint (``resume``): the index of the next episode
        and the step counter stored in it. The runner deletes stored episodes with
        ``index >= next_episode`` and periodic evaluations made after ``global_step``, so
        the database matches the checkpoint. (Recording an episode also replaces stored
        ones with the same or a higher index.)"""

    def record_evaluations(self, evaluations: list[EvaluationRecord]) -> None:
        """Commit the drives of one periodic evaluation (all with the same ``step``)."""

    def heartbeat(self) -> None:
        """Tell the database this worker is alive (cheap; rate-limited by the runner)."""

    def warn(self, message: str) -> None:
        """A one-line warning for the user (e.g. a checkpoint fallback)."""

    def should_stop(self) -> bool:
        """True once the run was cancelled (Ctrl-C, `torcs-lab cancel`): stop soon, cleanly."""

    def progress(self, step: int, total: int, **fields: object) -> None:
        """Progress for the display: step counter plus e.g. episode, track, last_return."""


class Trainer(Protocol):
    def train(self, config: RunConfig, ctx: RunContext) -> None:
        """Train until ``config.steps`` control steps or ``ctx.should_stop()``.

        Must checkpoint at the end (also when stopped) so ``resume`` can continue.
        Raises on failure; the runner marks the run failed with the error text.
        """


@dataclass(frozen=True)
class ExperimentOutline:
    """What a reader of results needs to know of an experiment in ``experiments.toml``:
    its figure, the label of each variant and the runs it should have."""

    name: str
    description: str = ""
    figure: int | None = None
    labels: dict[str, str] = field(default_factory=dict)  # variant -> label
    expected_runs: list[tuple[str, int]] = field(default_factory=list)  # (variant, seed)
