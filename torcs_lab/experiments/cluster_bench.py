"""The measurement behind ``torcs-lab bench cluster``: N short real runs on the Ray
executor against the same N runs on the local executor, on this machine.

Both train the same configs (``training.bench.bench_config``: paper networks, one
update per step, a small warm-up; seed i for run i) into one SQLite database in a
temporary folder, K at a time (K = cores by default: the local executor's K worker
processes, Ray's K CPUs with one per run). Throughput is the runs' summed training
steps over the wall time of the whole batch, start-up included (queue to the last
final status), so what Ray adds per run is in it. ``ratio`` = Ray / local (>= 0.9 is
the goal). Ray's costs on their own: ``ray_start_s`` (starting the local Ray), and per
run ``startup_s`` (submitted -> the task's first line on its node: worker process,
imports, scheduling).

The executors take turns (local, Ray, local, Ray, ...) for ``repeats`` rounds; the
medians are reported, with the load average before and after (a busy machine skews
both alike, but not always equally).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import select

from torcs_lab.db.engine import open_engine
from torcs_lab.db.models import Run
from torcs_lab.experiments.loader import PlannedRun
from torcs_lab.experiments.queue import queue_runs
from torcs_lab.machine import load_1m, machine_info


def _plan(experiment: str, runs: int, steps: int, warmup: int, track: str) -> list[PlannedRun]:
    from torcs_lab.training.bench import bench_config

    return [PlannedRun(experiment, "bench", i, bench_config(steps, warmup, track, seed=i))
            for i in range(runs)]


def _steps(engine: Any, ids: list[int]) -> int:
    with engine.connect() as conn:
        return int(sum(conn.scalars(select(Run.steps_done).where(Run.id.in_(ids)))))


def run_cluster_bench(runs: int = 4, steps: int = 3000, warmup: int = 200,
                      workers: int | None = None, track: str = "g-track-1",
                      repeats: int = 1, trainer_spec: str | None = None,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    import os

    from torcs_lab.experiments.cluster import connect, disconnect
    from torcs_lab.experiments.ray_executor import RayOptions, execute_on_ray
    from torcs_lab.experiments.runner import run_runs

    k = workers or min(runs, os.cpu_count() or 1)
    say = progress or (lambda _m: None)
    load_before = load_1m()
    local_rates: list[float] = []
    ray_rates: list[float] = []
    startups: list[float] = []
    statuses: dict[str, list[str]] = {"local": [], "ray": []}
    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        engine = open_engine(url)
        t0 = time.monotonic()
        connect(None, num_cpus=k)
        ray_start_s = time.monotonic() - t0
        try:
            for r in range(repeats):
                for executor in ("local", "ray"):
                    plan = _plan(f"bench-{executor}-{r}", runs, steps, warmup, track)
                    ids = queue_runs(engine, plan).queued
                    say(f"round {r + 1}/{repeats}: {runs} run(s) on the {executor} executor, "
                        f"{k} at a time")
                    t = time.monotonic()
                    if executor == "local":
                        fin = run_runs(url, ids, workers=k, trainer_spec=trainer_spec)
                    else:
                        rep = execute_on_ray(url, ids, options=RayOptions(max_in_flight=k),
                                             trainer_spec=trainer_spec)
                        fin = rep.finished
                        startups.extend(rep.startup_s.values())
                    wall = time.monotonic() - t
                    statuses[executor].extend(fin.get(i, "?") for i in ids)
                    rate = _steps(engine, ids) / wall
                    (local_rates if executor == "local" else ray_rates).append(rate)
                    say(f"  {rate:,.0f} steps/s over {wall:.1f} s")
        finally:
            disconnect()
            engine.dispose()
    local, ray_ = statistics.median(local_rates), statistics.median(ray_rates)
    return {
        "machine": machine_info(),
        "settings": {"runs": runs, "steps": steps, "warmup": warmup, "track": track,
                     "at_once": k, "repeats": repeats},
        "local_steps_per_s": round(local, 1),
        "ray_steps_per_s": round(ray_, 1),
        "ratio": round(ray_ / local, 3) if local else None,
        "ray_start_s": round(ray_start_s, 2),
        "startup_s_median": round(statistics.median(startups), 3) if startups else None,
        "startup_s_max": round(max(startups), 3) if startups else None,
        "statuses": statuses,
        "load_avg_1m_before": round(load_before, 2),
        "load_avg_1m_after": round(load_1m(), 2),
        "rounds": {"local": [round(x, 1) for x in local_rates],
                   "ray": [round(x, 1) for x in ray_rates]},
    }
