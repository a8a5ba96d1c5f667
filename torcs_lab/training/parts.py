"""What a training run is made of: its simulator, agent and observation vectors, the RNG
streams that keep a resumed run identical, the counters ``bench train`` reads, and the
progress bar of standalone training."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torcs_lab.common.config import RunConfig
from torcs_lab.common.control import action_layout


def track_rng(seed: int) -> np.random.Generator:
    """The RNG that draws each episode's track; its own stream, apart from the agent's."""
    return np.random.default_rng([seed, 0x7A4C])


def episode_seed(seed: int, episode: int) -> int:
    """Seed passed to ``env.reset`` for an episode, so a resumed run resets identically."""
    return (seed * 1_000_003 + episode) % (2**31)


LR_SCALE_EVERY = 1_000
"""The learning-rate schedule moves in steps of this many env steps (one call per step
would cost more than it changes)."""


def lr_scale(config: RunConfig, step: int) -> float:
    """The learning rates' multiplier after ``step`` env steps (``agent.lr_decay_to``):
    linear from 1 at step 0 to ``lr_decay_to`` at ``config.steps``, held between multiples
    of ``LR_SCALE_EVERY``, so that a resumed run picks up the same value from its step."""
    end = config.agent.lr_decay_to
    at = min(step - step % LR_SCALE_EVERY, config.steps)
    return 1.0 - (1.0 - end) * at / config.steps


@dataclass
class TrainStats:
    """What the last ``train`` call did (read by ``bench train``)."""

    steps: int = 0  # steps taken in this call (not counting steps before a resume)
    episodes: int = 0
    loop_start: float = 0.0  # time.monotonic() when the first step began
    loop_end: float = 0.0  # ... and when the last one ended (before the final checkpoint)
    updates: int = 0
    learn_start: float = 0.0  # time.monotonic() at the first gradient update (0: none yet)
    learn_start_step: int = 0  # steps taken in this call before that update
    lead_in_steps: int = 0  # simulator steps of random-start lead-ins (not in ``steps``)

    @property
    def steps_per_s(self) -> float:
        dt = self.loop_end - self.loop_start
        return self.steps / dt if dt > 0 else 0.0

    @property
    def learn_steps_per_s(self) -> float:
        """Steps per second once learning began (each step = env step + one update)."""
        dt = self.loop_end - self.learn_start
        n = self.steps - self.learn_start_step
        return n / dt if self.learn_start > 0 and dt > 0 else 0.0


def make_env(config: RunConfig) -> Any:
    """The real simulator for a run (imported lazily: the module loads without TORCS)."""
    from torcs_lab.torcs.env import TorcsEnv

    # speed_limit_kmh: the run's first; the trainer sets each episode's, evaluations theirs
    return TorcsEnv(config.tracks[0], control_hz=config.control_hz, pedals=config.pedals,
                    full_lock_kmh=config.full_lock_kmh,
                    speed_limit_kmh=config.speed_limit_at(0, 0),
                    angles=list(config.sensors.angles), car=config.car)


def make_agent(config: RunConfig, obs_dim: int, device: str) -> Any:
    from torcs_lab.agent import DDPGAgent

    layout = action_layout(config.pedals)
    return DDPGAgent(obs_dim, np.array(layout.low, dtype=np.float32),
                     np.array(layout.high, dtype=np.float32), config.agent,
                     output_activations=layout.activations, device=device, seed=config.seed)


def load_agent(path: Path, device: str, update_impl: str | None = None) -> Any:
    from torcs_lab.agent import DDPGAgent

    return DDPGAgent.load(path, device, update_impl=update_impl)


def resume_agent(path: Path, device: str) -> Any:
    """``load_agent`` for a resume: with the update backend the run was trained with
    (native and python round differently; a resume is meant to be bit for bit)."""
    from torcs_lab.agent import DDPGAgent

    first = DDPGAgent.load(path, device)
    saved = str(first.meta.get("saved_update_backend") or "")
    if saved in ("native", "python") and first.update_backend != saved:
        return DDPGAgent.load(path, device, update_impl=saved)
    return first


def make_mirror(config: RunConfig, builder: Any) -> Any:
    """The replay's mirror map for ``config`` (``mirror_replay``; None when off): the
    builder's observation map, and the steer changes sign (the pedals stay)."""
    if not config.mirror_replay:
        return None
    from torcs_lab.agent.replay import ReplayMirror

    perm, sign = builder.mirror(config.sensors.angles)
    names = action_layout(config.pedals).names
    action_sign = np.array([-1.0 if n == "steer" else 1.0 for n in names], dtype=np.float32)
    return ReplayMirror(perm, sign, action_sign)


def make_observation_builder(config: RunConfig) -> Any:
    from torcs_lab.agent import ObservationBuilder

    return ObservationBuilder.from_schema(config.sensors)


def simulator_errors() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """(simulator errors an episode may survive, those it may not: TORCS not set up)."""
    try:
        from torcs_lab.torcs.errors import TorcsError, TorcsNotInstalled
    except ImportError:  # pragma: no cover - env module missing
        return (), ()
    return (TorcsError,), (TorcsNotInstalled,)


class ProgressBar:
    """A rich progress bar for standalone training."""

    def __init__(self, total: int, done: int) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"), TimeRemainingColumn(), transient=False)
        self._task = self._progress.add_task("train", total=total, completed=done, info="")
        self._progress.start()

    def update(self, step: int, episode: int, track: str, smoothed: float | None,
               steps_per_s: float) -> None:
        ret = f"{smoothed:9.1f}" if smoothed is not None else "        -"
        self._progress.update(self._task, completed=step,
                              info=f"ep {episode} {track} smoothed {ret} {steps_per_s:5.0f} st/s")

    def close(self) -> None:
        self._progress.stop()
