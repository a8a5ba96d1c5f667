"""The measurement behind ``torcs-lab bench db``: how the read commands scale with the
size of the results database (the command lives in ``torcs_lab.cli.bench_cmds``).

It builds a synthetic database in a temporary folder (``runs`` runs, ``episodes``
episodes spread evenly over them, four evaluations per run; six of the runs form the
paper's ``odd-vs-even`` experiment so that ``report --figure 6`` has a full figure to
draw), then times the real CLI in fresh processes: ``--help``, ``runs``, ``show``,
``compare`` of four runs, ``report --figure 6`` and ``export`` of one run. Each command's
wall time is the median over ``repeats``; its peak memory is the child's maximum
resident set size (``wait4``). The same is done for a small database (``small_episodes``)
in the same call, so that the growth is a ratio measured on the same machine at the same
moment.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, insert

from torcs_lab.common.config import RunConfig
from torcs_lab.db.engine import open_engine, sqlite_path
from torcs_lab.db.episodes import refresh_run_stats
from torcs_lab.db.models import Episode, Evaluation, Experiment, Run
from torcs_lab.machine import machine_info
from torcs_lab.paths import REPO_ROOT

DEFAULT_RUNS = 100
DEFAULT_EPISODES = 1_000_000
DEFAULT_SMALL_EPISODES = 1_000
EVAL_TRACKS = ("g-track-2", "e-track-3", "ruudskogen", "street-1")
_CHUNK = 20_000


def _experiment_plan(runs: int) -> list[tuple[str, str, int]]:
    """(experiment, variant, seed) of each synthetic run: odd-vs-even first (figure 6)."""
    plan = [("odd-vs-even", v, s) for v in ("even", "odd") for s in (0, 1, 2)][:runs]
    i = 0
    while len(plan) < runs:
        plan.append((f"synthetic-{i // 6}", ("a", "b")[i % 2], (i // 2) % 3))
        i += 1
    return plan


def build_synthetic_db(url: str, runs: int, episodes: int, seed: int = 0) -> dict[str, Any]:
    """Fill the (empty) database at ``url``; returns what was written."""
    engine = open_engine(url)
    with engine.connect() as c:
        if c.execute(Run.__table__.select().limit(1)).first() is not None:
            raise ValueError(f"{engine.url.render_as_string()}: not empty; the benchmark "
                             "needs an empty database")
    rng = np.random.default_rng(seed)
    per_run = np.full(runs, episodes // runs)
    per_run[: episodes % runs] += 1
    t0 = datetime(2026, 1, 1)
    cfg = RunConfig(tracks=["g-track-1", "forza"], eval_tracks=list(EVAL_TRACKS))
    start = time.perf_counter()
    with engine.begin() as c:
        exp_ids: dict[str, int] = {}
        for exp, variant, s in _experiment_plan(runs):
            if exp not in exp_ids:
                exp_ids[exp] = c.execute(insert(Experiment).values(
                    name=exp, description="synthetic (bench db)", created=t0)
                ).inserted_primary_key[0]
            c.execute(insert(Run).values(
                experiment_id=exp_ids[exp], variant=variant, seed=s, status="done",
                config=cfg.model_dump(mode="json"), config_hash=cfg.config_hash(),
                steps=int(per_run[0]) * 1000, created=t0, attempts=1, resume=False,
                cancel_requested=False, steps_done=0))
    with engine.connect() as c:
        run_ids = sorted(c.execute(Run.__table__.select().with_only_columns(Run.id)).scalars())
    weights = {"speed": 1.0, "lateral": 1.0, "center": 1.0}
    for rid, n in zip(run_ids, per_run, strict=True):
        n = int(n)
        ret = np.cumsum(rng.normal(5.0, 200.0, n))
        length = rng.integers(50, 2000, n)
        step = np.concatenate(([0], np.cumsum(length)[:-1]))
        lap = np.where(rng.random(n) < 0.1, rng.uniform(40, 200, n), np.nan)
        for lo in range(0, n, _CHUNK):
            hi = min(n, lo + _CHUNK)
            rows = [{
                "run_id": rid, "episode_index": i, "global_step": int(step[i]),
                "track": "g-track-1" if i % 2 else "forza",
                "episode_return": float(ret[i]), "length": int(length[i]),
                "termination": "time_limit", "distance_m": float(length[i]) * 0.5,
                "laps": int(not np.isnan(lap[i])),
                "best_lap_s": None if np.isnan(lap[i]) else float(lap[i]),
                "mean_speed_kmh": 60.0, "damage": 0.0, "wall_s": 0.01,
                "reward_weights": weights, "created": t0 + timedelta(seconds=i),
            } for i in range(lo, hi)]
            with engine.begin() as c:
                c.execute(insert(Episode.__table__), rows)
        with engine.begin() as c:
            c.execute(insert(Evaluation), [{
                "run_id": rid, "checkpoint": "latest.pt", "track": t, "laps": 1,
                "distance_before_offroad_m": 1000.0, "lap_times_s": [100.0],
                "offroad_count": 0, "damage": 0.0, "created": t0} for t in EVAL_TRACKS])
        with engine.begin() as c:
            c.execute(Run.__table__.update().where(Run.id == rid)
                      .values(steps_done=int(step[-1] + length[-1])))
        refresh_run_stats(engine, rid)
    return {"runs": runs, "episodes": int(per_run.sum()), "build_s": time.perf_counter() - start,
            "size_bytes": _size_bytes(engine)}


def _size_bytes(engine: Engine) -> int | None:
    path = sqlite_path(engine.url.render_as_string(hide_password=False))
    if path is not None:
        engine.dispose()  # the last connection to close folds the WAL into the file
        return path.stat().st_size + sum(
            p.stat().st_size for p in path.parent.glob(path.name + "-wal"))
    if engine.dialect.name == "postgresql":
        with engine.connect() as c:
            return int(c.exec_driver_sql("SELECT pg_database_size(current_database())").scalar())
    return None


def _cli() -> list[str]:
    return [sys.executable, "-c", "from torcs_lab.cli import main; main()"]


def time_command(args: list[str], repeats: int, cwd: Path) -> dict[str, Any]:
    """Median wall time and the largest peak RSS of ``torcs-lab ARGS`` over ``repeats``."""
    times, rss, rc = [], [], 0
    env = os.environ | {"COLUMNS": "120"}
    for _ in range(repeats):
        t = time.perf_counter()
        p = subprocess.Popen(_cli() + args, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
        _, status, usage = os.wait4(p.pid, 0)
        times.append(time.perf_counter() - t)
        rss.append(usage.ru_maxrss / 1024)  # KiB -> MiB on Linux
        rc = os.waitstatus_to_exitcode(status)
        err = p.stderr.read().decode(errors="replace") if p.stderr else ""
        if rc != 0:
            raise RuntimeError(f"torcs-lab {' '.join(args)} failed ({rc}): {err[-2000:]}")
    return {"median_s": statistics.median(times), "times_s": times, "peak_rss_mb": max(rss)}


def measure_commands(url: str, repeats: int, out: Path) -> dict[str, Any]:
    exp_file = str(REPO_ROOT / "experiments.toml")
    commands = {
        "help": ["--help"],
        "runs": ["runs", "--db", url],
        "show": ["show", "run1", "--db", url],
        "compare": ["compare", "run1", "run2", "run3", "run4", "--db", url,
                    "--out", str(out / "compare")],
        "report_figure_6": ["report", "--figure", "6", "--db", url, "--experiments", exp_file,
                            "--out-dir", str(out)],
        "export": ["export", "run1", "--db", url, "--out", str(out / "run1.csv")],
    }
    return {name: time_command(args, repeats, out) for name, args in commands.items()}


def run_db_bench(runs: int = DEFAULT_RUNS, episodes: int = DEFAULT_EPISODES,
                 small_episodes: int = DEFAULT_SMALL_EPISODES, repeats: int = 3,
                 postgres_url: str | None = None) -> dict[str, Any]:
    """The whole benchmark; the dict is what ``bench db --json`` prints."""
    result: dict[str, Any] = {
        "machine": machine_info(),
        "settings": {"runs": runs, "episodes": episodes, "small_episodes": small_episodes,
                     "repeats": repeats},
    }
    with tempfile.TemporaryDirectory(prefix="bench-db-") as d:
        tmp = Path(d)
        targets = [("sqlite_small", f"sqlite:///{tmp / 'small.db'}", small_episodes),
                   ("sqlite", f"sqlite:///{tmp / 'large.db'}", episodes)]
        if postgres_url:
            targets.append(("postgresql", postgres_url, episodes))
        for name, url, n in targets:
            built = build_synthetic_db(url, min(runs, n), n)
            out = tmp / f"out-{name}"
            out.mkdir()
            cmds = measure_commands(url, repeats, out)
            size = built["size_bytes"]
            result[name] = {
                "episodes": built["episodes"], "runs": built["runs"],
                "build_s": round(built["build_s"], 1),
                "bytes_per_1000_episodes": None if size is None
                else round(size / built["episodes"] * 1000),
                "commands": cmds,
            }
        small, large = result["sqlite_small"]["commands"], result["sqlite"]["commands"]
        result["growth_vs_small"] = {k: large[k]["median_s"] / small[k]["median_s"]
                                     for k in large}
    return result
