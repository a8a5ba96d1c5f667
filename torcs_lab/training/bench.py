"""The measurement behind ``torcs-lab bench train``: end-to-end training throughput on the
real simulator (the command lives in ``torcs_lab.cli.bench_cmds``).

The baseline measured in the same call is the learner alone (the same agent's
act + observe + update on random vectors, no simulator), so the ratio says what
the simulator and the trainer's bookkeeping cost on top of the learning.

One measurement is a real ``DDPGTrainer.train`` in a fresh process (one torch
thread) on a real ``TorcsEnv``: paper networks, batch 32, a small warm-up, one
gradient update per environment step (run while TORCS simulates that step: the
trainer's overlap: the update may also run on the native backend's own thread while the loop
also reads the answer and stores the transition, or on the loop's thread; each repeat
measures both, and ``steps_per_s`` is the trainer's default's: the thread where there are
two cores per run, unless ``TORCS_LAB_UPDATE_THREAD`` says otherwise). The rate counts
the steps after the first update (env step + action + reward + replay write + one update
each), so the warm-up does not flatter it. ``--runs K`` starts K such processes at once
(behind a barrier) and reports their summed steps over the common wall time.

Memory: each run samples its resident set every 250 steps (``/proc/self/statm``) and
reports its peak (``getrusage``), next to what its replay buffer holds: the buffer is
allocated lazily (zeroed pages), so the resident set grows as it fills, and
``--buffer-size`` small enough to fill within ``--steps`` shows the full-buffer cost.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torcs_lab.machine import machine_info
from torcs_lab.training.cores import update_thread_wanted

DEFAULT_STEPS = 3000
DEFAULT_WARMUP = 200


def bench_config(steps: int, warmup: int, track: str, seed: int = 0,
                 buffer_size: int | None = None, sensors: str = "all") -> Any:
    """The run config of one measurement (paper defaults apart from length and warm-up)."""
    from torcs_lab.common.config import RunConfig

    agent: dict[str, Any] = {"warmup_steps": warmup}
    if buffer_size is not None:
        agent["buffer_size"] = buffer_size
    return RunConfig.model_validate({
        "tracks": [track], "steps": steps + warmup, "seed": seed,
        "agent": agent, "checkpoint_every": 1_000_000, "sensors": {"mask": sensors},
    })


def _rss_mb() -> float:
    """This process's resident set now, MiB (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _one_run(args: tuple[int, int, str, int, Any, int | None, str, bool]) -> dict[str, Any]:
    steps, warmup, track, seed, barrier, buffer_size, sensors, update_thread = args
    import torch

    torch.set_num_threads(1)
    from torcs_lab.training.context import LocalRunContext
    from torcs_lab.training.trainer import DDPGTrainer

    class _SamplingContext(LocalRunContext):
        """Samples the resident set at each progress report (every 250 steps)."""

        rss: list[tuple[int, float]]

        def progress(self, step: int, total: int, **fields: object) -> None:
            super().progress(step, total, **fields)
            self.rss.append((step, round(_rss_mb(), 1)))

    config = bench_config(steps, warmup, track, seed, buffer_size, sensors)
    with tempfile.TemporaryDirectory(prefix="bench-train-") as d:
        ctx = _SamplingContext(checkpoint_dir=Path(d))
        ctx.rss = [(0, round(_rss_mb(), 1))]
        trainer = DDPGTrainer(device="cpu", threads=1, checkpoint_every_s=None,
                              update_thread=update_thread)
        if barrier is not None:
            barrier.wait()
        trainer.train(config, ctx)
        s = trainer.last_stats
        return {"steps": s.steps - s.learn_start_step, "start": s.learn_start,
                "end": s.loop_end, "episodes": s.episodes,
                "steps_per_s": s.learn_steps_per_s, "all_steps_per_s": s.steps_per_s,
                "peak_rss_mb": _peak_rss_mb(), "rss_mb": ctx.rss,
                "replay_capacity": config.agent.buffer_size,
                "replay_filled": min(s.steps, config.agent.buffer_size)}


def _learner_only(args: tuple[int, int, str, str]) -> float:
    """The baseline: the same agent's act + observe + update on recorded-size vectors,
    no simulator, no trainer (what the loop would reach if env and bookkeeping were free)."""
    steps, warmup, track, sensors = args
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from torcs_lab.training.parts import make_agent, make_observation_builder

    config = bench_config(steps, warmup, track, sensors=sensors)
    dim = make_observation_builder(config).dim
    agent = make_agent(config, dim, "cpu")
    rng = np.random.default_rng(0)
    xs = rng.uniform(-1, 1, size=(256, dim)).astype(np.float32)
    for i in range(warmup):
        x = xs[i % 256]
        agent.observe(x, agent.act(x), 0.0, xs[(i + 1) % 256], False, False)
    t0 = time.monotonic()
    for i in range(steps):
        x = xs[i % 256]
        a = agent.act(x)
        agent.observe(x, a, float(x[0]), xs[(i + 1) % 256], False, False)
        agent.update()
    return steps / (time.monotonic() - t0)


def measure_learner(steps: int, warmup: int, track: str, sensors: str = "all") -> float:
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.map(_learner_only, [(steps, warmup, track, sensors)])[0]


INTERLEAVE_BLOCK = 50  # steps per block of the interleaved measurement


def _interleaved(args: tuple[int, int, str]) -> dict[str, list[float]]:
    """The trainer's step three ways in one process, in turns of ``INTERLEAVE_BLOCK`` steps,
    so that a change of the machine's speed (this VM's comes in phases of seconds) hits all
    three alike: ``inline`` (act, send, update, receive, reward, observe: the update on the
    loop's thread), ``thread`` (act, start the update on the native thread, send, receive,
    reward, observe), ``learner`` (act, observe, update on stored vectors, no simulator).
    One real TorcsEnv; two agents of the same config (the thread's and the others'), so
    that neither agent's weights move between cores. Returns ms per step of each block."""
    steps, warmup, track = args
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from torcs_lab.training.parts import make_agent, make_env, make_observation_builder
    from torcs_lab.training.reward import episode_reward
    from torcs_lab.training.termination import TerminationMonitor

    config = bench_config(steps, warmup, track)
    builder = make_observation_builder(config)
    plain, threaded = (make_agent(config, builder.dim, "cpu") for _ in range(2))
    env = make_env(config)
    monitor, reward_fn = TerminationMonitor(config.termination), episode_reward(config, 0)
    xs = np.random.default_rng(0).uniform(-1, 1, size=(256, builder.dim)).astype(np.float32)
    out: dict[str, list[float]] = {"inline": [], "thread": [], "learner": []}
    modes = list(out)
    limit = config.episode.limit(0)

    def new_episode(seed: int) -> np.ndarray:
        obs, _ = env.reset(seed=seed)
        monitor.reset()
        plain.episode_start()
        threaded.episode_start()
        return builder.build(obs)

    try:
        x, n, done_steps, turn = new_episode(0), 0, 0, 0
        while done_steps < steps + warmup:
            # the warm-up (no updates yet) fills both agents' buffers, in turns
            mode = modes[turn % 3] if done_steps >= warmup else modes[turn % 2]
            agent = threaded if mode == "thread" else plain
            t0, k, ended = time.perf_counter(), 0, False
            while k < INTERLEAVE_BLOCK and not ended:
                if mode == "learner":
                    z = xs[(done_steps + k) % 256]
                    a = agent.act(z)
                    agent.observe(z, a, float(z[0]), xs[(done_steps + k + 1) % 256], False,
                                  False)
                    agent.update()
                    k += 1
                    continue
                a = agent.act(x)
                if mode == "thread":
                    agent.update(background=True)
                    env.send_action(a)
                else:
                    env.send_action(a)
                    agent.update()
                obs, _, env_done, _, _ = env.receive()
                r, x2 = reward_fn(obs, a), builder.build(obs)
                n, k = n + 1, k + 1
                terminated = env_done or monitor.check(obs) is not None
                ended = terminated or n >= limit
                agent.observe(x, a, r, x2, terminated, ended and not terminated)
                x = x2
            agent.settle()
            if done_steps >= warmup:
                out[mode].append((time.perf_counter() - t0) / k * 1000.0)
            done_steps, turn = done_steps + k, turn + 1
            if ended:
                x, n = new_episode(done_steps), 0
    finally:
        env.close()
    return out


def measure_interleaved(steps: int, warmup: int, track: str) -> dict[str, Any]:
    """:func:`_interleaved` in a fresh process: medians of its blocks and their ratios."""
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        blocks = pool.map(_interleaved, [(steps, warmup, track)])[0]
    med = {m: statistics.median(v) for m, v in blocks.items()}
    return {"block_steps": INTERLEAVE_BLOCK, "blocks": {m: len(v) for m, v in blocks.items()},
            "ms_per_step": med,
            "thread_vs_learner": med["learner"] / med["thread"],
            "inline_vs_learner": med["learner"] / med["inline"],
            "thread_vs_inline": med["inline"] / med["thread"]}


def measure(steps: int, runs: int, warmup: int, track: str,
            buffer_size: int | None = None, sensors: str = "all",
            update_thread: bool = True) -> dict[str, Any]:
    """One repeat: ``runs`` processes at once; the summed rate over the common wall time.
    ``update_thread``: the trainer's (False: each update on the loop's own thread)."""
    ctx = mp.get_context("spawn")  # a clean interpreter: no inherited torch threads
    with ctx.Manager() as manager:
        barrier = manager.Barrier(runs) if runs > 1 else None
        with ctx.Pool(runs, maxtasksperchild=1) as pool:  # one run per process: its own peak
            out = pool.map(_one_run, [(steps, warmup, track, i, barrier, buffer_size,
                                       sensors, update_thread) for i in range(runs)])
    # time.monotonic is CLOCK_MONOTONIC: one clock for all processes of the machine
    wall = max(o["end"] for o in out) - min(o["start"] for o in out)
    total = sum(o["steps"] for o in out)
    first = out[0]
    return {"steps_per_s": total / wall if wall > 0 else 0.0,
            "per_run_steps_per_s": [o["steps_per_s"] for o in out],
            "episodes": [o["episodes"] for o in out],
            "memory": {"peak_rss_mb": max(o["peak_rss_mb"] for o in out),
                       "rss_mb_by_step": _thin(first["rss_mb"], 12),
                       "replay_capacity": first["replay_capacity"],
                       "replay_filled": first["replay_filled"]}}


def _thin(samples: list[tuple[int, float]], keep: int) -> list[tuple[int, float]]:
    """At most ``keep`` samples, evenly spaced, the first and the last included."""
    if len(samples) <= keep:
        return samples
    idx = {round(i * (len(samples) - 1) / (keep - 1)) for i in range(keep)}
    return [samples[i] for i in sorted(idx)]


def run_bench(steps: int, runs: int, repeats: int, warmup: int, track: str,
              progress: Callable[[str], None] | None = None,
              buffer_size: int | None = None) -> dict[str, Any]:
    """Run the benchmark; returns the result dict (what ``--json`` prints).

    ``progress(message)`` is told what is measured next.
    """
    say = progress or (lambda _msg: None)
    single, parallel, learner, inline, threaded = [], [], [], [], []
    # what the trainer would do by default, alone and as one of `runs` at once
    thread_single, thread_parallel = update_thread_wanted(1), update_thread_wanted(runs)
    memory: dict[str, Any] = {}
    t0 = time.monotonic()
    info = machine_info()
    for r in range(repeats):
        say(f"repeat {r + 1}/{repeats}: learner alone ...")
        learner.append(measure_learner(steps, warmup, track))
        # both ways of updating, each repeat; steps_per_s is the default one's
        say(f"repeat {r + 1}/{repeats}: 1 run, the update on the loop's thread ...")
        one = measure(steps, 1, warmup, track, buffer_size, update_thread=False)
        inline.append(one["steps_per_s"])
        memory = one["memory"]  # of the last repeat's single run
        say(f"repeat {r + 1}/{repeats}: 1 run, the update thread ...")
        threaded.append(measure(steps, 1, warmup, track, buffer_size,
                                update_thread=True)["steps_per_s"])
        single.append(threaded[-1] if thread_single else inline[-1])
        if runs > 1:
            say(f"repeat {r + 1}/{repeats}: {runs} runs in parallel ...")
            parallel.append(measure(steps, runs, warmup, track, buffer_size,
                                    update_thread=thread_parallel)["steps_per_s"])
    say("interleaved: the loop with the update thread, without it, and the learner alone, "
        f"in turns of {INTERLEAVE_BLOCK} steps ...")
    interleaved = measure_interleaved(3 * steps, warmup, track)
    s_med = statistics.median(single)
    p_med = statistics.median(parallel) if parallel else None
    l_med = statistics.median(learner)
    i_med = statistics.median(inline)
    t_med = statistics.median(threaded)
    return {
        "bench": "train",
        "machine": info,
        "settings": {"steps": steps, "warmup": warmup, "runs": runs, "repeats": repeats,
                     "track": track, "threads_per_run": 1, "batch_size": 32,
                     "actor_hidden": [300, 400], "critic_hidden": [300, 600],
                     "updates_per_step": 1, "control_hz": 50.0,
                     "buffer_size": memory.get("replay_capacity")},
        "steps_per_s": s_med,
        "parallel_steps_per_s": p_med,
        "parallel_ratio": (p_med / s_med) if p_med and s_med else None,
        "learner_only_steps_per_s": l_med,
        "update_thread": {"single": thread_single,
                          "parallel": thread_parallel if runs > 1 else None},
        "interleaved": interleaved,
        "inline_update_steps_per_s": i_med,
        "update_thread_steps_per_s": t_med,
        "update_thread_ratio": t_med / i_med if i_med else None,
        "loop_overhead_ms_per_step": (1000.0 / s_med - 1000.0 / l_med) if s_med else None,
        "single_samples": single,
        "parallel_samples": parallel,
        "learner_samples": learner,
        "inline_update_samples": inline,
        "update_thread_samples": threaded,
        "memory": memory,
        "wall_s": time.monotonic() - t0,
    }


def run_inputs_bench(steps: int, repeats: int, warmup: int, track: str,
                     masks: tuple[str, ...] = ("all", "even", "odd"),
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The cost of a training step against the observation's size (the paper's Figures 5-6
    masks: 29, 16, 15 inputs): per repeat and mask, in turn, the learner alone and one
    real run; medians per mask and their ratio to the first mask (the baseline)."""
    from torcs_lab.training.parts import make_observation_builder

    say = progress or (lambda _msg: None)
    t0 = time.monotonic()
    info = machine_info()
    learner: dict[str, list[float]] = {m: [] for m in masks}
    train: dict[str, list[float]] = {m: [] for m in masks}
    for r in range(repeats):
        for m in masks:  # interleaved, so a change in the machine's load hits every mask
            say(f"repeat {r + 1}/{repeats}: {m} sensors, learner alone ...")
            learner[m].append(measure_learner(steps, warmup, track, m))
            say(f"repeat {r + 1}/{repeats}: {m} sensors, 1 run ...")
            train[m].append(measure(steps, 1, warmup, track, sensors=m)["steps_per_s"])
    base = masks[0]
    rows = []
    for m in masks:
        lm, tm = statistics.median(learner[m]), statistics.median(train[m])
        rows.append({
            "mask": m, "inputs": make_observation_builder(
                bench_config(steps, warmup, track, sensors=m)).dim,
            "learner_steps_per_s": lm, "steps_per_s": tm,
            "ms_per_step": 1000.0 / tm if tm else None,
            "learner_ratio_vs_base": lm / statistics.median(learner[base]),
            "ratio_vs_base": tm / statistics.median(train[base]),
            "learner_samples": learner[m], "samples": train[m],
        })
    return {"bench": "inputs", "machine": info,
            "settings": {"steps": steps, "warmup": warmup, "repeats": repeats, "track": track,
                         "masks": list(masks), "baseline": base, "threads_per_run": 1,
                         "batch_size": 32},
            "masks": rows, "wall_s": time.monotonic() - t0}
