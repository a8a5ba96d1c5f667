"""``torcs-lab bench train``: end-to-end training throughput on the real simulator.

The baseline measured in the same call is the learner alone (the same agent's
act + observe + update on random vectors, no simulator), so the ratio says what
the simulator and the trainer's bookkeeping cost on top of the learning.

One measurement is a real ``DDPGTrainer.train`` in a fresh process (one torch
thread) on a real ``TorcsEnv``: paper networks, batch 32, a small warm-up, one
gradient update per environment step. The rate counts the steps after the first
update (env step + action + reward + replay write + one update each), so the
warm-up does not flatter it. ``--runs K`` starts K such processes at once
(behind a barrier) and reports their summed steps over the common wall time.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import typer

from torcs_lab.machine import cpu_model, load_1m

DEFAULT_STEPS = 3000
DEFAULT_WARMUP = 200


def bench_config(steps: int, warmup: int, track: str, seed: int = 0) -> Any:
    """The run config of one measurement (paper defaults apart from length and warm-up)."""
    from torcs_lab.common.config import RunConfig

    return RunConfig.model_validate({
        "tracks": [track], "steps": steps + warmup, "seed": seed,
        "agent": {"warmup_steps": warmup}, "checkpoint_every": 1_000_000,
    })


def _one_run(args: tuple[int, int, str, int, Any]) -> dict[str, float]:
    steps, warmup, track, seed, barrier = args
    import torch

    torch.set_num_threads(1)
    from torcs_lab.training.context import LocalRunContext
    from torcs_lab.training.trainer import DDPGTrainer

    config = bench_config(steps, warmup, track, seed)
    with tempfile.TemporaryDirectory(prefix="bench-train-") as d:
        ctx = LocalRunContext(checkpoint_dir=Path(d))
        trainer = DDPGTrainer(device="cpu", threads=1)
        if barrier is not None:
            barrier.wait()
        trainer.train(config, ctx)
        s = trainer.last_stats
        return {"steps": s.steps - s.learn_start_step, "start": s.learn_start,
                "end": s.loop_end, "episodes": s.episodes,
                "steps_per_s": s.learn_steps_per_s, "all_steps_per_s": s.steps_per_s}


def _learner_only(args: tuple[int, int, str]) -> float:
    """The baseline: the same agent's act + observe + update on recorded-size vectors,
    no simulator, no trainer (what the loop would reach if env and bookkeeping were free)."""
    steps, warmup, track = args
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from torcs_lab.training.trainer import make_agent, make_observation_builder

    config = bench_config(steps, warmup, track)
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


def measure_learner(steps: int, warmup: int, track: str) -> float:
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.map(_learner_only, [(steps, warmup, track)])[0]


def measure(steps: int, runs: int, warmup: int, track: str) -> dict[str, Any]:
    """One repeat: ``runs`` processes at once; the summed rate over the common wall time."""
    ctx = mp.get_context("spawn")  # a clean interpreter: no inherited torch threads
    with ctx.Manager() as manager:
        barrier = manager.Barrier(runs) if runs > 1 else None
        with ctx.Pool(runs) as pool:
            out = pool.map(_one_run, [(steps, warmup, track, i, barrier) for i in range(runs)])
    # time.monotonic is CLOCK_MONOTONIC: one clock for all processes of the machine
    wall = max(o["end"] for o in out) - min(o["start"] for o in out)
    total = sum(o["steps"] for o in out)
    return {"steps_per_s": total / wall if wall > 0 else 0.0,
            "per_run_steps_per_s": [o["steps_per_s"] for o in out],
            "episodes": [o["episodes"] for o in out]}


def machine() -> dict[str, Any]:
    import torch

    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__, "load_1min_before": round(load_1m(), 2)}


def run_bench(steps: int, runs: int, repeats: int, warmup: int, track: str,
              progress: bool = True) -> dict[str, Any]:
    single, parallel, learner = [], [], []
    t0 = time.monotonic()
    info = machine()
    for r in range(repeats):
        if progress:
            typer.echo(f"repeat {r + 1}/{repeats}: learner alone ...", err=True)
        learner.append(measure_learner(steps, warmup, track))
        if progress:
            typer.echo(f"repeat {r + 1}/{repeats}: 1 run ...", err=True)
        single.append(measure(steps, 1, warmup, track)["steps_per_s"])
        if runs > 1:
            if progress:
                typer.echo(f"repeat {r + 1}/{repeats}: {runs} runs in parallel ...", err=True)
            parallel.append(measure(steps, runs, warmup, track)["steps_per_s"])
    s_med = statistics.median(single)
    p_med = statistics.median(parallel) if parallel else None
    l_med = statistics.median(learner)
    return {
        "bench": "train",
        "machine": info,
        "settings": {"steps": steps, "warmup": warmup, "runs": runs, "repeats": repeats,
                     "track": track, "threads_per_run": 1, "batch_size": 32,
                     "actor_hidden": [300, 400], "critic_hidden": [300, 600],
                     "updates_per_step": 1, "control_hz": 50.0},
        "steps_per_s": s_med,
        "parallel_steps_per_s": p_med,
        "parallel_ratio": (p_med / s_med) if p_med and s_med else None,
        "learner_only_steps_per_s": l_med,
        "loop_overhead_ms_per_step": (1000.0 / s_med - 1000.0 / l_med) if s_med else None,
        "single_samples": single,
        "parallel_samples": parallel,
        "learner_samples": learner,
        "wall_s": time.monotonic() - t0,
    }


def bench_train(
    steps: int = typer.Option(DEFAULT_STEPS, "--steps", min=100,
                              help="Steps per run measured after the warm-up."),
    runs: int = typer.Option(2, "--runs", min=1,
                             help="Runs in parallel for the parallel number (one core each)."),
    repeats: int = typer.Option(3, "--repeats", min=1, help="Repeats; medians are reported."),
    warmup: int = typer.Option(DEFAULT_WARMUP, "--warmup", min=32,
                               help="Warm-up steps (no updates) before the measured steps."),
    track: str = typer.Option("g-track-1", "--track", help="Track driven."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """End-to-end training steps/s on real TORCS: env + one update per step.

    Paper networks (actor 300-400, critic 300-600), batch 32, one torch thread
    per run; 1 run, then --runs runs in parallel (separate processes). Medians
    over --repeats. Numbers on a shared machine are noisy: compare only with
    a baseline measured in the same call.
    """
    from torcs_lab.torcs.tracks import UnknownTrackError, find_track

    try:
        find_track(track)
    except UnknownTrackError as e:
        raise typer.BadParameter(str(e), param_hint="--track") from None
    res = run_bench(steps, runs, repeats, warmup, track, progress=not as_json)
    if as_json:
        typer.echo(json.dumps(res))
        return
    m, s = res["machine"], res["settings"]
    typer.echo(f"machine: {m['cpu']}, {m['cores']} cores, python {m['python']}, "
               f"torch {m['torch']}, load before {m['load_1min_before']}")
    typer.echo(f"settings: {s['steps']} measured steps after {s['warmup']} warm-up steps, "
               f"track {s['track']}, batch 32, actor 300-400, critic 300-600, 1 update/step, "
               f"1 thread per run, {s['repeats']} repeats")
    typer.echo(f"learner alone:  median {res['learner_only_steps_per_s']:8.1f} steps/s   "
               "samples " + ", ".join(f"{x:.1f}" for x in res["learner_samples"])
               + "   (act + observe + update, no simulator: the baseline)")
    typer.echo(f"1 run:          median {res['steps_per_s']:8.1f} steps/s   samples "
               + ", ".join(f"{x:.1f}" for x in res["single_samples"]))
    typer.echo(f"ratio 1 run / learner alone: "
               f"{res['steps_per_s'] / res['learner_only_steps_per_s']:.2f}x "
               f"(simulator + trainer cost {res['loop_overhead_ms_per_step']:.2f} ms/step)")
    if res["parallel_steps_per_s"] is not None:
        typer.echo(f"{s['runs']} runs at once: median {res['parallel_steps_per_s']:8.1f} "
                   "steps/s   samples " + ", ".join(f"{x:.1f}" for x in res["parallel_samples"]))
        typer.echo(f"ratio parallel/single: {res['parallel_ratio']:.2f}x "
                   f"(ideal {s['runs']}.00x)")


def register(bench_app: typer.Typer) -> None:
    bench_app.command("train")(bench_train)
