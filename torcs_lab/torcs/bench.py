"""The measurement behind ``torcs-lab bench env`` (the command lives in
``torcs_lab.cli.bench_cmds``): TorcsEnv throughput and reset latency on real TORCS.

Measures, with the scripted controller driving (:func:`scripted_action`):

- ``raw``: the bare SCR round trip (socket send/recv, no parsing) replaying the very
  action datagrams of the env run on a fresh race, so TORCS simulates the same
  trajectory: the baseline, measured in the same run, that says what the env costs;
- ``env``: steps/s through ``TorcsEnv.step`` (parse, dict, gearbox, info) plus the
  controller;
- ``reset``: wall time of ``TorcsEnv.reset()`` up to the first observation, after an
  episode (the next race was pre-launched meanwhile) and back to back (a fresh
  torcs-bin has to load);
- ``parallel``: K processes, one env each, stepping at the same time (sum of steps/s).

Medians over ``--repeats``. Other processes on the machine skew the numbers: the
load average is printed with them.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time
from typing import Any

from torcs_lab.machine import machine_info

DEFAULT_TRACK = "g-track-1"


def _run_env(env: Any, steps: int, record: list[bytes] | None = None) -> float:
    """Steps/s over ``steps`` env steps with the scripted controller (resets on race end).

    ``record`` collects the action datagrams sent, for :func:`_run_raw` to replay.
    """
    from torcs_lab.torcs.controllers import scripted_action

    obs, _ = env.reset()
    if record is not None:
        fmt = env._format

        def _format(*args: Any) -> bytes:
            msg = fmt(*args)
            record.append(msg)
            return msg

        env._format = _format
    try:
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _r, term, _t, _i = env.step(scripted_action(obs))
            if term:
                obs, _ = env.reset()
        return steps / (time.perf_counter() - t0)
    finally:
        if record is not None:
            env._format = fmt


def _run_raw(env: Any, actions: list[bytes]) -> float:
    """Steps/s of the bare SCR round trip: the same action datagrams, replayed on a fresh
    race (same trajectory, the simulation is deterministic), with no parsing at all."""
    env.reset()
    sock = env.race.client.sock
    send, recv = sock.send, sock.recv
    t0 = time.perf_counter()
    for msg in actions:
        send(msg)
        if recv(16384)[:1] == b"*":
            env.reset()
            sock = env.race.client.sock
            send, recv = sock.send, sock.recv
    return len(actions) / (time.perf_counter() - t0)


def _worker(args: tuple[str, float, int]) -> tuple[int, float, float]:
    track, hz, steps = args
    from torcs_lab.torcs.env import TorcsEnv

    env = TorcsEnv(track, control_hz=hz)
    try:
        env.reset()  # warm-up: process start-up is not part of the stepping rate
        t0 = time.perf_counter()
        rate = _run_env(env, steps)
        return steps, rate, time.perf_counter() - t0
    finally:
        env.close()


def run_bench(
    control_hz: float = 50.0,
    envs: int = 2,
    steps: int = 20_000,
    repeats: int = 3,
    track: str = DEFAULT_TRACK,
    progress: Any = None,
) -> dict[str, Any]:
    """Run the benchmark; returns the result dict (what ``--json`` prints)."""
    from torcs_lab.torcs.env import TorcsEnv

    env = TorcsEnv(track, control_hz=control_hz)
    from torcs_lab.torcs.controllers import scripted_action

    env_rates, raw_rates, resets, cold, par_rates = [], [], [], [], []
    try:
        env.reset()  # warm-up (first process start reads the track files cold)
        for _ in range(repeats):
            actions: list[bytes] = []
            env_rates.append(_run_env(env, steps, record=actions))
            # the usual case: reset after an episode (the next race was pre-launched)
            for _ in range(3):
                t0 = time.perf_counter()
                obs, _ = env.reset()
                resets.append((time.perf_counter() - t0) * 1e3)
                for _ in range(500):  # 10 s of driving: time for the next pre-launch
                    obs, *_ = env.step(scripted_action(obs))
            if progress:
                progress()
            raw_rates.append(_run_raw(env, actions))
            # back to back: nothing pre-launched is ready yet
            for _ in range(3):
                t0 = time.perf_counter()
                env.reset()
                cold.append((time.perf_counter() - t0) * 1e3)
            if progress:
                progress()
    finally:
        env.close()
    if envs > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(envs) as pool:
            for _ in range(repeats):
                out = pool.map(_worker, [(track, control_hz, steps)] * envs)
                # each worker times its own stepping (start-up excluded); they overlap
                wall = max(o[2] for o in out)
                par_rates.append(sum(o[0] for o in out) / wall)
                if progress:
                    progress()
    env_med = statistics.median(env_rates)
    raw_med = statistics.median(raw_rates)
    return {
        "steps_per_s": round(env_med, 1),
        "raw_steps_per_s": round(raw_med, 1),
        "env_vs_raw": round(env_med / raw_med, 3),
        "reset_ms": round(statistics.median(resets), 2),
        "reset_ms_max": round(max(resets), 2),
        "reset_back_to_back_ms": round(statistics.median(cold), 2),
        "parallel_steps_per_s": round(statistics.median(par_rates), 1) if par_rates else None,
        "parallel_vs_single": (
            round(statistics.median(par_rates) / env_med, 3) if par_rates else None
        ),
        "settings": {
            "control_hz": control_hz,
            "envs": envs,
            "steps": steps,
            "repeats": repeats,
            "track": track,
            "action_repeat": int(round(50 / control_hz)),
        },
        "machine": machine_info(),
        "runs": {
            "env": [round(x, 1) for x in env_rates],
            "raw": [round(x, 1) for x in raw_rates],
            "parallel": [round(x, 1) for x in par_rates],
        },
    }
