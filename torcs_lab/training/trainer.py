"""The training loop: one DDPG agent driving the real TORCS through ``TorcsEnv``.

One run = the run's resolved ``RunConfig`` + a ``DDPGAgent`` + a ``TorcsEnv``:

- each episode drives a track drawn from ``config.tracks`` by a seeded RNG (its
  state is checkpointed, so a resumed run draws the same tracks);
- with ``config.random_start`` an episode may begin where a scripted lead-in leaves
  the car along the lap (``torcs_lab.training.lead_in``): simulator steps only, not the
  episode's, the budget's or the replay's;
- with ``config.speed_limit_kmh`` the env's rev limiter is set at each episode's start to
  the schedule's value for that episode and step, or to the limit earned so far
  (``torcs_lab.training.speed_limit``); it is kept in the trainer state (the periodic
  evaluations and the checkpoints' agent files drive with the last episode's limit) and
  with each episode's record;
- the episode is cut at ``config.episode.limit(k)`` steps (``truncated``: the
  agent bootstraps from the last state), or ends early (``terminated``) by
  ``config.termination`` (turned away from the track axis, off road, no progress)
  or when the race engine ends the car's race;
- the reward of Ganesh et al. with the episode's scheduled weights
  (``torcs_lab.training.reward``) is computed here from the SCR observation;
- one gradient update per environment step (the agent returns ``None`` during
  its warm-up), run while TORCS simulates the step when the env splits ``step``
  into ``send_action`` / ``receive`` (``TorcsEnv`` does): that update sees the
  transitions up to the previous step, not the one being simulated;
- checkpoints every ``config.checkpoint_every`` episodes (counted from episode 0,
  so an interrupted run checkpoints on the same episodes as an uninterrupted one), at
  the end and when stopped (``torcs_lab.training.checkpoints``); and, so that a killed
  run loses minutes rather than episodes (50 episodes of 1500-2000 steps are an hour),
  also after any episode that ends more than ``checkpoint_every_s`` seconds after the
  last checkpoint: that one writes ``latest`` only, not ``best``, so the wall clock never
  changes what a run keeps;
- a stop mid-episode forgets that episode: the agent returns to its snapshot of the
  episode's start (``DDPGAgent.snapshot``/``rollback``) and that is what the stop
  checkpoint holds, so stop + resume gives the uninterrupted run's episodes bit for bit;
- a resume loads ``latest``, else (damaged) ``previous`` with a warning; a checkpoint of
  another run (``ctx.run_uid``) or config is refused.
"""

from __future__ import annotations

import copy
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import EpisodeRecord, RunContext
from torcs_lab.common.summaries import SMOOTHING_EPISODES, evaluation_score
from torcs_lab.training import checkpoints as ckpt
from torcs_lab.training.agent_file import write_agent_file
from torcs_lab.training.cores import update_thread_wanted
from torcs_lab.training.lead_in import (
    RandomStart,
    agent_best_lap,
    agent_laps,
    lap_length_m,
    lead_in,
)
from torcs_lab.training.parts import (
    LR_SCALE_EVERY,
    ProgressBar,
    TrainStats,
    episode_seed,
    lr_scale,
    make_agent,
    make_env,
    make_mirror,
    make_observation_builder,
    resume_agent,
    simulator_errors,
    track_rng,
)
from torcs_lab.training.periodic import PeriodicEvaluator
from torcs_lab.training.reward import episode_reward
from torcs_lab.training.speed_limit import SpeedLimit
from torcs_lab.training.termination import (
    ENV_ERROR,
    RACE_END,
    RUN_END,
    STOPPED,
    TIME_LIMIT,
    TerminationMonitor,
)
from torcs_lab.training.warmup import ScriptedWarmup, drives

SMOOTHING_WINDOW = SMOOTHING_EPISODES  # the smoothed return: one definition everywhere
STOP_POLL_EVERY = 50  # steps between ctx.should_stop() polls
HEARTBEAT_EVERY = 500
PROGRESS_EVERY = 250
MAX_ENV_ERRORS = 3  # consecutive episodes lost to simulator errors before the run fails
CHECKPOINT_EVERY_S = 600.0  # a kill loses at most ~10 min (+ one episode) of training


class DDPGTrainer:
    """Trains one run (the ``Trainer`` protocol of ``torcs_lab.common.records``).

    ``device``: ``cpu``, ``cuda`` or ``auto`` (the runner resolves ``--device``
    against ``config.device`` and passes the result). ``show_progress``: draw a
    rich progress bar (for standalone use; the runner has its own display).
    ``threads``: ``torch.set_num_threads`` for this process (1 by default: the
    paper's networks at batch 32 run fastest on one core, and parallel runs
    then do not fight over cores); ``None`` leaves torch's setting alone.
    ``env_factory`` builds the environment (default: the real ``TorcsEnv``).
    ``checkpoint_every_s``: the most seconds of training a kill can lose (checked at the
    end of each episode); ``None`` checkpoints on ``config.checkpoint_every`` only.
    ``update_thread``: run each step's update (and the actor's forward pass) on the native
    backend's own thread while this thread sends the action, reads the answer, computes the
    reward and stores the transition (the agent's ``update(background=True)``; the same
    results bit for bit); False keeps it on this thread, between sending the action and
    reading the answer. ``None``: ``torcs_lab.training.cores.update_thread_wanted()`` (on
    where there are two cores per run training at once, unless ``TORCS_LAB_UPDATE_THREAD``
    says otherwise). Without the native backend (or with parameter noise) it is always the
    latter.
    """

    def __init__(self, device: str = "cpu", show_progress: bool = False, *,
                 threads: int | None = 1,
                 env_factory: Callable[[RunConfig], Any] | None = None,
                 checkpoint_every_s: float | None = CHECKPOINT_EVERY_S,
                 update_thread: bool | None = None) -> None:
        self.device = device
        self.update_thread = update_thread_wanted() if update_thread is None \
            else update_thread
        self.checkpoint_every_s = checkpoint_every_s
        self.show_progress = show_progress
        self.threads = threads
        self.env_factory = env_factory or make_env
        self.last_stats = TrainStats()

    # ------------------------------------------------------------------ set-up

    def _restore(self, config: RunConfig, ctx: RunContext, obs_dim: int,
                 device: str) -> tuple[Any, ckpt.TrainerState, np.random.Generator]:
        rng = track_rng(config.seed)
        uid = _run_uid(ctx)
        fresh = ckpt.TrainerState(config_hash=config.config_hash(), run_uid=uid)
        if not ctx.resume:
            return make_agent(config, obs_dim, device), fresh, rng
        found = self._resumable(config, ctx, device, uid)
        if found is None:  # nothing saved yet: start over, drop stale episodes
            ctx.resumed(0, 0)
            return make_agent(config, obs_dim, device), fresh, rng
        agent, state = found
        state.run_uid = state.run_uid or uid
        if state.track_rng:
            rng.bit_generator.state = state.track_rng
        ctx.resumed(state.episode, state.global_step)
        return agent, state, rng

    @staticmethod
    def _resumable(config: RunConfig, ctx: RunContext, device: str,
                   uid: str) -> tuple[Any, ckpt.TrainerState] | None:
        """The newest good checkpoint of the run: ``latest``, else ``previous`` (with a
        warning); None (with a warning) when the folder has neither. A checkpoint of
        another run or config is refused; only damaged ones left is an error."""
        cdir = ctx.checkpoint_dir
        name = f"run{ctx.run_id}" if ctx.run_id else None
        problems: list[tuple[str, ckpt.CheckpointError]] = []
        for which in (ckpt.LATEST, ckpt.PREVIOUS):
            try:
                agent, state = ckpt.read_checkpoint(
                    cdir, which, run_uid=uid or None, config_hash=config.config_hash(),
                    run_name=name, loader=resume_agent, device=device)
            except ckpt.CheckpointMismatch as e:
                raise ckpt.CheckpointMismatch(f"cannot resume: {e}") from None
            except ckpt.CheckpointError as e:
                problems.append((which, e))
                continue
            if problems:
                _warn(ctx, f"{problems[0][1]}; resuming from the previous checkpoint "
                      f"{ckpt.agent_path(cdir, which)} (episode {state.episode}, step "
                      f"{state.global_step}) instead")
            if uid and not state.run_uid:
                _warn(ctx, f"checkpoint {ckpt.agent_path(cdir, which)} was written before "
                      "checkpoints recorded their run's id: checked by config hash only")
            saved = str((getattr(agent, "meta", None) or {}).get("saved_update_backend") or "")
            now = str(getattr(agent, "update_backend", "") or "")
            if saved and now and saved != now:
                _warn(ctx, f"the run was trained with the {saved} update and this resume "
                      f"computes it with the {now} one (is the native update built? make "
                      "native): the episodes from here on are not bit for bit those of an "
                      "uninterrupted run")
            return agent, state
        damaged = [e for _w, e in problems if isinstance(e, ckpt.CheckpointDamaged)]
        if damaged:
            raise ckpt.CheckpointDamaged(
                f"cannot resume: {damaged[0]}, and no good checkpoint is left in {cdir}; "
                "run it again without --resume to start it over")
        _warn(ctx, f"no checkpoint to resume from in {cdir}: starting over from episode 0")
        return None

    def _checkpoint(self, agent: Any, state: ckpt.TrainerState, rng: np.random.Generator,
                    ctx: RunContext, *, regular: bool = True) -> None:
        """Write ``latest`` (the old one becomes ``previous``). ``regular`` checkpoints (every
        ``checkpoint_every`` episodes and at the run's end) also consider ``best``; the
        extra ones (when a run is stopped, every ``checkpoint_every_s``) do not, so that a
        stopped and resumed run keeps the same ``best`` as an uninterrupted one."""
        if ctx.lost:
            return  # the run was taken over by another worker: the folder is theirs now
        state.track_rng = rng.bit_generator.state
        state.run_uid = state.run_uid or _run_uid(ctx)
        smoothed = _mean(state.recent_returns)
        if regular and smoothed is not None and (state.best_smoothed_return is None
                                                 or smoothed > state.best_smoothed_return):
            state.best_smoothed_return = smoothed
            ckpt.write_checkpoint(ctx.checkpoint_dir, ckpt.BEST, agent, state.copy(),
                                  include_replay=False)
        ckpt.write_checkpoint(ctx.checkpoint_dir, ckpt.LATEST, agent, state,
                              include_replay=True, keep_previous=True)

    @staticmethod
    def _snapshot(agent: Any, state: ckpt.TrainerState, rng: np.random.Generator,
                  recent: deque[float], rows_ahead: int) -> dict[str, Any]:
        """The run's state at an episode start, to return to if it is stopped mid-episode
        (see ``DDPGAgent.snapshot``)."""
        take = getattr(agent, "snapshot", None)
        return {"agent": take(rows_ahead) if callable(take) else None,
                "state": state.copy(), "rng": copy.deepcopy(rng.bit_generator.state),
                "recent": list(recent)}

    # ------------------------------------------------------------------ loop

    def train(self, config: RunConfig, ctx: RunContext) -> None:
        """Train until ``config.steps`` steps or ``ctx.should_stop()``; checkpoint at the end."""
        import torch

        if self.threads is not None:
            torch.set_num_threads(self.threads)
        device = self.device
        builder = make_observation_builder(config)
        agent, state, rng = self._restore(config, ctx, builder.dim, device)
        agent.mirror = make_mirror(config, builder)
        noise_sd = config.observation_noise
        lr_decays = config.agent.lr_decay_to != 1.0
        speed_limit = SpeedLimit(config)

        def sensed(obs: dict[str, Any]) -> np.ndarray:
            x = builder.build(obs)
            if noise_sd > 0.0:  # drawn from the run's generator: a resume replays it
                x += rng.normal(0.0, noise_sd, x.shape).astype(np.float32)
            return x
        self.last_stats = stats = TrainStats()
        if state.global_step >= config.steps:
            return  # already finished: nothing to do (a resume of a complete run)

        env = self.env_factory(config)
        monitor = TerminationMonitor(config.termination)
        evaluator = PeriodicEvaluator(config, self.env_factory)
        warmup = ScriptedWarmup(config)
        starts = RandomStart(config)
        evaluator.start(state.global_step)
        recent: deque[float] = deque(state.recent_returns, maxlen=SMOOTHING_WINDOW)
        env_errors, fatal_errors = simulator_errors()
        bar = ProgressBar(config.steps, state.global_step) if self.show_progress else None
        stopped = False
        consecutive_errors = 0
        stats.loop_start = last_checkpoint = time.monotonic()
        rate_t, rate_step = stats.loop_start, state.global_step
        steps_per_s = 0.0
        try:
            while state.global_step < config.steps and not stopped:
                k = state.episode
                limit = config.episode.limit(k)
                # where to return to if the run is stopped mid-episode: the checkpoint
                # then is this episode's start, so a resume replays it exactly
                start = self._snapshot(agent, state, rng, recent, limit)
                track = config.tracks[int(rng.integers(len(config.tracks)))]
                reward_fn = episode_reward(config, k, state.global_step)
                if speed_limit.limited:  # the episode's (its lead-in and warm-up drive it too)
                    env.speed_limit_kmh = speed_limit.episode_start(state, k, state.global_step)
                weights = reward_fn.weights
                t0 = time.monotonic()
                first_step = state.global_step
                ep_return = 0.0
                speed_sum = 0.0
                n = 0
                info: dict[str, Any] = {}
                start_dist = 0.0
                reason = TIME_LIMIT
                try:
                    obs, info = env.reset(seed=episode_seed(config.seed, k),
                                          options={"track": track})
                    laps_before = -1  # on the grid: every lap is the agent's own
                    lead_in_steps = 0
                    plan = starts.plan(k, lap_length_m(track))
                    if plan is not None:
                        handover = lead_in(env, obs, info, plan)
                        if handover is None:  # the race ended in the lead-in: the grid
                            obs, info = env.reset(seed=episode_seed(config.seed, k),
                                                  options={"track": track})
                        else:
                            obs, info = handover.obs, handover.info
                            stats.lead_in_steps += handover.steps
                            lead_in_steps = handover.steps
                            laps_before = int(info.get("laps", 0) or 0)
                    start_dist = float(obs["distRaced"][0])
                    x = sensed(obs)
                    monitor.reset()
                    agent.episode_start()
                    if lr_decays:  # from the step alone: a resumed run sets the same
                        agent.set_lr_scale(lr_scale(config, state.global_step))
                    # overlap: send the action, update while the simulator runs the step,
                    # then read its observation (that update cannot see this step yet)
                    split = hasattr(env, "send_action") and hasattr(env, "receive")
                    # or on the agent's own thread, which runs the update while this one
                    # also reads the answer and stores the transition (act() waits for it)
                    background = split and self.update_thread and bool(
                        getattr(agent, "can_update_in_background", False))
                    scripted = warmup.episode(k, state.global_step)
                    while True:
                        action = drives(scripted, agent, obs, x)
                        if split:
                            if background:  # started first: the thread runs it meanwhile
                                learned = agent.update(background=True)
                                env.send_action(action)
                            else:
                                env.send_action(action)
                                learned = agent.update()
                            obs, _, env_done, _, info = env.receive()
                        else:
                            obs, _, env_done, _, info = env.step(action)
                        r = reward_fn(obs, action)
                        x2 = sensed(obs)
                        n += 1
                        state.global_step += 1
                        ep_return += r
                        speed_sum += float(obs["speedX"][0])
                        why = monitor.check(obs)
                        terminated = env_done or why is not None
                        truncated = False
                        if terminated:
                            reason = why or str(info.get("termination") or RACE_END)
                        elif n >= limit:
                            truncated, reason = True, TIME_LIMIT
                        elif state.global_step >= config.steps:
                            truncated, reason = True, RUN_END
                        elif n % STOP_POLL_EVERY == 0 and ctx.should_stop():
                            truncated, reason, stopped = True, STOPPED, True
                        agent.observe(x, action, r, x2, terminated, truncated)
                        if not split:
                            learned = agent.update()
                        if learned is not None and not stats.learn_start:
                            stats.learn_start = time.monotonic()
                            stats.learn_start_step = stats.steps + n
                        x = x2
                        if lr_decays and state.global_step % LR_SCALE_EVERY == 0:
                            agent.set_lr_scale(lr_scale(config, state.global_step))
                        if n % HEARTBEAT_EVERY == 0:
                            ctx.heartbeat()
                        if state.global_step % PROGRESS_EVERY == 0:
                            now = time.monotonic()
                            steps_per_s = (state.global_step - rate_step) / max(now - rate_t,
                                                                                1e-9)
                            rate_t, rate_step = now, state.global_step
                            self._progress(ctx, bar, state, config, track, recent,
                                           steps_per_s)
                        if terminated or truncated:
                            break
                    if background:
                        agent.settle()  # what follows reads the networks
                    consecutive_errors = 0
                except env_errors as exc:
                    if isinstance(exc, fatal_errors):
                        raise  # no retry helps: the message says how to set up
                    consecutive_errors += 1
                    if consecutive_errors >= MAX_ENV_ERRORS:
                        raise RuntimeError(
                            f"TORCS failed in {MAX_ENV_ERRORS} consecutive episodes "
                            f"(last on track {track!r}): {exc}") from exc
                    reason = ENV_ERROR
                    first = (str(exc).splitlines() or [type(exc).__name__])[0]
                    _warn(ctx, f"TORCS failed in episode {k} on {track} after {n} steps "
                          f"({first}); " + ("drawing the episode again" if n == 0 else
                                            "the episode ends as env_error and training "
                                            "goes on with a fresh TORCS"))
                    if n == 0:
                        continue  # reset failed: nothing happened, draw the episode again
                stats.loop_end = time.monotonic()
                if reason == STOPPED and start["agent"] is not None:
                    # stopped mid-episode: forget the partial episode (not recorded), so
                    # that the stop checkpoint is this episode's start (bitwise resume)
                    agent.rollback(start["agent"])
                    state = start["state"]
                    rng.bit_generator.state = start["rng"]
                    recent = deque(start["recent"], maxlen=SMOOTHING_WINDOW)
                    self._progress(ctx, bar, state, config, track, recent, steps_per_s)
                    break
                record = EpisodeRecord(
                    index=k,
                    global_step=first_step,
                    track=track,
                    episode_return=float(ep_return),
                    length=n,
                    termination=reason,
                    # distRaced starts negative behind the start line: count from the reset
                    distance_m=float(info.get("distance_raced", start_dist)) - start_dist,
                    laps=agent_laps(info, laps_before),
                    best_lap_s=agent_best_lap(info, laps_before),
                    mean_speed_kmh=speed_sum / n if n else 0.0,
                    damage=float(info.get("damage", 0.0) or 0.0),
                    wall_s=stats.loop_end - t0,
                    reward_weights=weights.as_dict(),
                    lead_in_steps=lead_in_steps,
                    speed_limit_kmh=state.speed_limit_kmh,
                )
                ctx.record_episode(record)
                speed_limit.after_episode(state, record)
                recent.append(record.episode_return)
                state.recent_returns = list(recent)
                state.episode += 1
                stats.episodes += 1
                stats.steps += n
                self._progress(ctx, bar, state, config, track, recent, steps_per_s,
                               last_return=record.episode_return)
                if evaluator.due(state.global_step):
                    self._evaluate(evaluator, agent, builder, state, config, ctx)
                if state.episode % config.checkpoint_every == 0:  # counted from episode 0
                    self._checkpoint(agent, state, rng, ctx)
                    last_checkpoint = time.monotonic()
                elif (self.checkpoint_every_s is not None
                      and time.monotonic() - last_checkpoint >= self.checkpoint_every_s):
                    self._checkpoint(agent, state, rng, ctx, regular=False)
                    last_checkpoint = time.monotonic()
                if not stopped and ctx.should_stop():
                    stopped = True
            state.finished = state.global_step >= config.steps
            if state.finished and evaluator.enabled and evaluator.last_step != state.global_step:
                # the final policy, on the same tracks: the last point of the curve
                self._evaluate(evaluator, agent, builder, state, config, ctx)
            stats.updates = int(getattr(agent, "updates", 0))
            self._checkpoint(agent, state, rng, ctx, regular=state.finished)
        finally:
            if bar is not None:
                bar.close()
            close = getattr(env, "close", None)
            if close is not None:
                close()

    @staticmethod
    def _evaluate(evaluator: PeriodicEvaluator, agent: Any, builder: Any,
                  state: ckpt.TrainerState, config: RunConfig, ctx: RunContext) -> None:
        """A periodic evaluation, recorded; the agent is kept as ``eval-best`` when it drove
        the training tracks better than at every earlier mark (needs ``eval_train_tracks``:
        held-out tracks never choose an agent)."""
        # with the speed limit the agent was last trained under (that of its last episode)
        records = evaluator.run(agent, builder, state.global_step,
                                speed_limit_kmh=state.speed_limit_kmh)
        ctx.record_evaluations(records)
        if not ctx.lost:  # every mark's driver, for picks after the run (scorecard --pick)
            write_agent_file(agent, config, ckpt.eval_agent_path(ctx.checkpoint_dir,
                                                                 state.global_step),
                             f"{Path(ctx.checkpoint_dir).name} (seed {config.seed}, run uid "
                             f"{ctx.run_uid or 'none'}), periodic evaluation at step "
                             f"{state.global_step}",
                             state.speed_limit_kmh)
        train = [r for r in records if r.track in config.tracks]
        if not config.eval_train_tracks or not train or ctx.lost:
            return
        score = evaluation_score([r.laps for r in train],
                                 [r.distance_before_offroad_m for r in train])
        if state.best_eval_score is None or score > tuple(state.best_eval_score):
            state.best_eval_score = [float(score[0]), float(score[1])]
            state.run_uid = state.run_uid or _run_uid(ctx)
            ckpt.write_checkpoint(ctx.checkpoint_dir, ckpt.EVAL_BEST, agent, state.copy(),
                                  include_replay=False)

    @staticmethod
    def _progress(ctx: RunContext, bar: ProgressBar | None, state: ckpt.TrainerState,
                  config: RunConfig, track: str, recent: deque[float], steps_per_s: float,
                  last_return: float | None = None) -> None:
        smoothed = _mean(recent)
        if last_return is None and recent:
            last_return = recent[-1]
        ctx.progress(state.global_step, config.steps, episode=state.episode, track=track,
                     last_return=last_return, smoothed_return=smoothed,
                     steps_per_s=steps_per_s)
        if bar is not None:
            bar.update(state.global_step, state.episode, track, smoothed, steps_per_s)


def _run_uid(ctx: RunContext) -> str:
    """The run's ``runs.uid`` (``""`` for a standalone run)."""
    return ctx.run_uid or ""


def _warn(ctx: RunContext, message: str) -> None:
    ctx.warn(message)


def _mean(values: Any) -> float | None:
    values = list(values)
    return float(sum(values) / len(values)) if values else None

