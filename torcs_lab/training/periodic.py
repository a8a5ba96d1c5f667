"""Evaluation during training: every ``eval_every`` steps the deterministic policy drives
the run's evaluation tracks (and, with ``eval_train_tracks``, its training tracks).

The drive happens between two training episodes, on an env of its own, with
``agent.act(explore=False)``: no exploration noise is drawn, no transition is stored and
no RNG of the run advances, so a run with periodic evaluation trains exactly as one
without it. The drives are recorded as evaluations with the run's step, so the database
holds laps and distance on unseen tracks against training steps (the curve behind the
paper's Figure 3 claim). A resumed run redoes the evaluations made after its checkpoint
(``RunContext.resumed`` drops them).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from collections.abc import Callable
from typing import Any

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EvaluationRecord
from torcs_lab.training.evaluate import drive

log = logging.getLogger(__name__)


def evaluation_tracks(config: RunConfig) -> list[str]:
    """The tracks a periodic evaluation drives: held-out first, then (optionally) the
    training tracks, each once."""
    tracks = list(config.eval_tracks)
    if config.eval_train_tracks:
        tracks += [t for t in config.tracks if t not in tracks]
    return tracks


class PeriodicEvaluator:
    """Says when an evaluation is due and performs it.

    ``env_factory`` builds the env the drives use (the trainer's factory: the real
    ``TorcsEnv`` by default); it is made for each evaluation and closed after it, so no
    simulator is held between evaluations.
    """

    def __init__(self, config: RunConfig, env_factory: Callable[[RunConfig], Any]) -> None:
        self.config = config
        self.every = config.eval_every
        self.tracks = evaluation_tracks(config)
        self.env_factory = env_factory
        self.next_due: int | None = None
        self.last_step: int | None = None

    @property
    def enabled(self) -> bool:
        return self.every is not None and bool(self.tracks)

    def start(self, global_step: int) -> None:
        """Set the next mark after ``global_step`` (a fresh run: ``eval_every``)."""
        if self.every is not None:
            self.next_due = (global_step // self.every + 1) * self.every

    def due(self, global_step: int) -> bool:
        return self.enabled and self.next_due is not None and global_step >= self.next_due

    def run(self, agent: Any, builder: Any, global_step: int, *,
            speed_limit_kmh: float | None = None) -> list[EvaluationRecord]:
        """Drive every evaluation track once (``eval_laps`` laps); records carry the step.

        ``speed_limit_kmh``: the rev limiter the drives run under, for a run with
        ``speed_limit_kmh`` (the trainer passes its last training episode's: the agent was
        trained under it); None: the run's limit at ``global_step`` (episode unknown: a
        schedule over episodes reads its value at the run's end)."""
        from torcs_lab.torcs.errors import TorcsError

        cfg = self.config
        env = self.env_factory(cfg)
        if cfg.speed_limit_kmh is not None:
            if speed_limit_kmh is None:
                speed_limit_kmh = cfg.speed_limit_at(sys.maxsize, global_step)
            env.speed_limit_kmh = speed_limit_kmh

        def policy(x: Any) -> Any:
            return agent.act(x, explore=False)

        out: list[EvaluationRecord] = []
        try:
            for i, track in enumerate(self.tracks):
                for attempt in (1, 2):  # a crashed or hung torcs-bin: the drive is repeatable
                    try:
                        r = drive(env, policy, builder, track, cfg.eval_laps,
                                  control_hz=cfg.control_hz, seed=cfg.seed + i,
                                  checkpoint=f"step {global_step}")
                    except TorcsError as e:
                        if attempt == 2:
                            log.warning("evaluation at step %d on %s failed twice: %s",
                                        global_step, track, e)
                        continue
                    out.append(dataclasses.replace(r.record, step=global_step))
                    break
        finally:
            close = getattr(env, "close", None)
            if close is not None:
                close()
        self.last_step = global_step
        if self.every is not None:
            self.next_due = (global_step // self.every + 1) * self.every
        return out
