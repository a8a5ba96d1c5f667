"""A stand-in trainer for queue/runner tests: fakes episodes deterministically, no TORCS.

It honours the Trainer contract: checkpoints (a JSON file) into ctx.checkpoint_dir,
resumes from it (calling ctx.resumed), polls ctx.should_stop(), reports progress.
Knobs through the environment (so real worker processes can use it too):
  STANDIN_EPISODE_S   seconds of sleep per fake episode (default 0)
  STANDIN_LOG         file to append "<run_id> <pid> <event>" lines to
  STANDIN_FAIL_RUN    run id whose training raises (to test the failed path)
"""

from __future__ import annotations

import json
import math
import os
import random
import time

from torcs_lab.common.config import RunConfig, scheduled_value
from torcs_lab.common.records import EpisodeRecord, RunContext

CHECKPOINT = "standin-checkpoint.json"


def fake_return(seed: int, index: int, center: float) -> float:
    """Deterministic learning curve: rises with the episode index, noise from the seed."""
    rng = random.Random(seed * 100_003 + index)
    return 100.0 * math.log1p(index) * (1.5 - 0.5 * center) + rng.uniform(-20, 20)


class StandInTrainer:
    """Fake trainer: episodes of ``episode.limit(k)`` steps (capped by the budget)."""

    def __init__(self, device: str = "cpu", show_progress: bool = False):
        self.device = device

    def _log(self, ctx: RunContext, event: str) -> None:
        path = os.environ.get("STANDIN_LOG")
        if path:
            with open(path, "a") as f:
                f.write(f"{ctx.run_id} {os.getpid()} {event}\n")

    def train(self, config: RunConfig, ctx: RunContext) -> None:
        sleep_s = float(os.environ.get("STANDIN_EPISODE_S", "0"))
        self._log(ctx, "start")
        if os.environ.get("STANDIN_FAIL_RUN") == str(ctx.run_id):
            raise RuntimeError("stand-in trainer asked to fail")
        ckpt = ctx.checkpoint_dir / CHECKPOINT
        index, step = 0, 0
        if ctx.resume and ckpt.exists():
            state = json.loads(ckpt.read_text())
            index, step = state["next_episode"], state["global_step"]
            ctx.resumed(index, step)
            self._log(ctx, f"resumed {index}")
        rng = random.Random(config.seed)
        while step < config.steps and not ctx.should_stop():
            length = min(config.episode.limit(index), config.steps - step)
            track = config.tracks[rng.randrange(len(config.tracks))]
            weights = {
                k: scheduled_value(getattr(config.reward, k), index, step)
                for k in ("speed", "lateral", "center")
            }
            if sleep_s:
                time.sleep(sleep_s)
            ctx.record_episode(
                EpisodeRecord(
                    index=index,
                    global_step=step,
                    track=track,
                    episode_return=fake_return(config.seed, index, weights["center"]),
                    length=length,
                    termination="time_limit",
                    distance_m=length * 0.5,
                    laps=index % 2,
                    best_lap_s=90.0 - index * 0.1 if index % 2 else None,
                    mean_speed_kmh=80.0,
                    damage=0.0,
                    wall_s=sleep_s,
                    reward_weights=weights,
                )
            )
            index += 1
            step += length
            ctx.progress(step, config.steps, episode=index, track=track, last_return=1.0)
            if index % config.checkpoint_every == 0:
                _write(ckpt, {"next_episode": index, "global_step": step})
        _write(ckpt, {"next_episode": index, "global_step": step})
        self._log(ctx, "end")


def _write(path, state: dict) -> None:  # type: ignore[no-untyped-def]
    """Atomically, like the real checkpoints: a process killed mid-write (a node removed
    by the cluster tests) leaves the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)
