"""``torcs-lab bench env|update|learn|train|db|cluster``: the benchmark commands (numbers go to
docs/benchmarks.md).

The measuring lives beside what it measures (``torcs_lab.torcs.bench``,
``torcs_lab.agent.bench``, ``torcs_lab.training.bench``, ``torcs_lab.db.bench``,
``torcs_lab.experiments.cluster_bench``: plain
functions returning the result dict that ``--json`` prints); these commands check the
options, show progress and print. Every result has the same ``machine`` section
(``torcs_lab.machine.machine_info``).
"""

from __future__ import annotations

import json
from typing import Any, Literal

import typer

from torcs_lab.cli.options import check_control_hz, check_track, err, fail, new_app
from torcs_lab.torcs.bench import DEFAULT_TRACK
from torcs_lab.training.bench import DEFAULT_STEPS, DEFAULT_WARMUP

UpdateImpl = Literal["fused", "native", "python", "autograd"]  # DDPGAgent's update_impl

bench_app = new_app(
    "Benchmarks: medians over repeats, with the baseline measured in the same run."
)
JSON_HELP = "Print one JSON object instead."


def _machine_line(m: dict[str, Any]) -> str:
    return (f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
            f"torch {m['torch']}, load avg {m['load_avg_1m']}")


def _json_or_machine(res: dict[str, Any], as_json: bool) -> dict[str, Any] | None:
    """``--json``: print the result, return None (the command is done). Otherwise print
    the machine line every benchmark starts with and return the result's settings."""
    if as_json:
        typer.echo(json.dumps(res))
        return None
    typer.echo(_machine_line(res["machine"]))
    return res.get("settings", {})


@bench_app.command("env")
def bench_env(
    control_hz: float = typer.Option(
        50.0, "--control-hz", help="Control rate (must divide 50): 50 or 5 typically."
    ),
    envs: int = typer.Option(
        2, "--envs", min=1, help="Parallel env processes for the parallel run (1 skips it)."
    ),
    steps: int = typer.Option(20_000, "--steps", min=1, help="Env steps per measurement."),
    repeats: int = typer.Option(3, "--repeats", min=1, help="Repeats; medians are reported."),
    track: str = typer.Option(DEFAULT_TRACK, "--track", metavar="TRACK", help="Track to drive."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """TorcsEnv steps/s (1 env and K in parallel) and reset latency on real TORCS."""
    from rich.progress import Progress

    from torcs_lab.torcs.bench import run_bench
    from torcs_lab.torcs.errors import TorcsError

    check_control_hz(control_hz)
    check_track(track)
    total = repeats * 2 + (repeats if envs > 1 else 0)
    try:
        with Progress(console=err, transient=True) as prog:
            task = prog.add_task("bench env", total=total)
            res = run_bench(
                control_hz, envs, steps, repeats, track, progress=lambda: prog.advance(task)
            )
    except TorcsError as e:
        raise fail(str(e), 1) from None
    if (s := _json_or_machine(res, as_json)) is None:
        return
    typer.echo(f"settings: {s['control_hz']:g} Hz ({s['action_repeat']} tick(s) per step), "
               f"track {s['track']}, {s['steps']:,} steps x {s['repeats']} repeats, "
               f"{s['envs']} parallel envs")
    typer.echo(f"raw SCR round trip (baseline): {res['raw_steps_per_s']:,.0f} steps/s")
    typer.echo(f"TorcsEnv + scripted controller: {res['steps_per_s']:,.0f} steps/s "
               f"({res['env_vs_raw']:.2f}x baseline)")
    typer.echo(f"reset after an episode: {res['reset_ms']:.1f} ms median (max "
               f"{res['reset_ms_max']:.1f}); back to back: {res['reset_back_to_back_ms']:.1f} ms")
    if res["parallel_steps_per_s"] is not None:
        typer.echo(f"{s['envs']} envs in parallel: {res['parallel_steps_per_s']:,.0f} steps/s "
                   f"total ({res['parallel_vs_single']:.2f}x one env)")


@bench_app.command("update")
def bench_update(
    batch: int = typer.Option(32, "--batch", min=1, help="Minibatch size."),
    threads: int = typer.Option(None, "--threads", min=1,
                                help="torch.set_num_threads (default: torch's choice)."),
    repeats: int = typer.Option(5, "--repeats", min=1, help="Timed blocks; the median counts."),
    updates: int = typer.Option(200, "--updates", min=1, help="Updates per timed block."),
    impl: UpdateImpl = typer.Option("fused", "--impl", help="Our update implementation."),
    sb3: bool = typer.Option(True, "--sb3/--no-sb3", help="Also time stable-baselines3."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Gradient updates/s of the paper's DDPG networks (29 inputs): ours vs the autograd
    reference update ("eager") vs stable-baselines3 DDPG, measured side by side in this run."""
    from torcs_lab.agent.bench import run_update_bench

    with err.status("measuring") as status:
        res = run_update_bench(batch, threads, repeats, updates, impl, sb3,
                               progress=lambda m: status.update(f"measuring {m}"))
    if (s := _json_or_machine(res, as_json)) is None:
        return
    typer.echo(f"settings: batch {s['batch']}, threads {s['threads']}, median of "
               f"{s['repeats']} x {s['updates_per_repeat']} updates, impl {s['update_impl']}")
    typer.echo(f"ours        {res['updates_per_s']:8.1f} updates/s "
               f"({res['ms_per_update']:.2f} ms per update, {s['update_impl']}: "
               f"{s['update_backend']})")
    fl = res["floor"]
    typer.echo(f"floor       {res['floor_ms']:.2f} ms = {fl['products']} products "
               f"({fl['mflop']:.1f} MFLOP) {res['gemm_floor_ms']:.2f} + fused Adam "
               f"{res['adam_floor_ms']:.2f} + soft target update {res['target_floor_ms']:.2f}; "
               f"ours / floor = {res['overhead_vs_floor']:.2f}x")
    typer.echo(f"eager       {res['eager_updates_per_s']:8.1f} updates/s  "
               f"ours/eager = {res['ratio_vs_eager']:.2f}x (autograd reference update)")
    if res["ratio_vs_sb3"] is not None:
        typer.echo(f"SB3 DDPG    {res['sb3_updates_per_s']:8.1f} updates/s  "
                   f"ours/SB3 = {res['ratio_vs_sb3']:.2f}x")
    pair = res["paired"]
    each = pair["overhead_vs_floor_each"]
    line = (f"per repeat  ours / floor median {pair['overhead_vs_floor']:.2f}x "
            f"({min(each):.2f}-{max(each):.2f})")
    if pair["ratio_vs_sb3"] is not None:
        line += f", ours/SB3 median {pair['ratio_vs_sb3']:.2f}x"
    typer.echo(line + " (each repeat's own ratio: its blocks seconds apart)")


@bench_app.command("learn")
def bench_learn(
    seeds: int = typer.Option(3, "--seeds", min=1, help="Seeds 0..N-1."),
    steps: int = typer.Option(30_000, "--steps", min=1, help="Env steps per seed."),
    threads: int = typer.Option(None, "--threads", min=1, help="torch.set_num_threads."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Pendulum-v1 correctness check: mean return of the deterministic policy over 10
    evaluation episodes after STEPS steps, per seed; passes when >= -250 for at least
    2 of 3 seeds (exit code 1 otherwise)."""
    from rich.progress import Progress

    from torcs_lab.agent.bench import run_learn_bench, seeds_needed

    with Progress(console=err, transient=True) as prog:
        tasks: dict[int, Any] = {}

        def progress(seed: int, step: int) -> None:
            if seed not in tasks:
                tasks[seed] = prog.add_task(f"seed {seed}", total=steps)
            prog.update(tasks[seed], completed=step)

        out = run_learn_bench(seeds, steps, threads, progress=progress)
    if as_json:
        typer.echo(json.dumps(out))
    else:
        for r in out["seeds"]:
            typer.echo(f"seed {r['seed']}: mean eval return {r['mean_return']:8.1f} "
                       f"({r['wall_s']:.0f} s, {r['updates']} updates)")
        typer.echo(f"{'PASS' if out['passed'] else 'FAIL'}: >= {out['bar']} needed for "
                   f"{seeds_needed(seeds)} of {seeds} seeds")
    if not out["passed"]:
        raise typer.Exit(1)


# the options of the benchmarks that train on real TORCS (bench train, bench inputs)
RUN_STEPS_OPTION = typer.Option(DEFAULT_STEPS, "--steps", min=100,
                                help="Steps per run measured after the warm-up.")
REPEATS_OPTION = typer.Option(3, "--repeats", min=1, help="Repeats; medians are reported.")
WARMUP_OPTION = typer.Option(DEFAULT_WARMUP, "--warmup", min=32,
                             help="Warm-up steps (no updates) before the measured steps.")
TRACK_OPTION = typer.Option(DEFAULT_TRACK, "--track", metavar="TRACK", help="Track driven.")


@bench_app.command("train")
def bench_train(
    steps: int = RUN_STEPS_OPTION,
    runs: int = typer.Option(2, "--runs", min=1,
                             help="Runs in parallel for the parallel number (one core each)."),
    repeats: int = REPEATS_OPTION,
    warmup: int = WARMUP_OPTION,
    track: str = TRACK_OPTION,
    buffer_size: int = typer.Option(None, "--buffer-size", min=32, metavar="N",
                                    help="Replay capacity (default: the agent's, 100,000); "
                                    "below --steps + --warmup the buffer fills and the "
                                    "memory line shows a full buffer's cost."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """End-to-end training steps/s on real TORCS: env + one update per step.

    Paper networks (actor 300-400, critic 300-600), batch 32, one torch thread
    per run; 1 run with each update on the loop's thread (while TORCS
    simulates) and 1 run with the update thread (TORCS_LAB_UPDATE_THREAD; the
    first line's "1 run" is the default's), then --runs runs in parallel
    (separate processes). Medians over --repeats. Then
    the same three (update thread, loop's thread, learner alone) in one process,
    in turns of 50 steps over 3 x --steps: paired, so the machine's phases of
    speed hit all three alike. Numbers on a shared machine are noisy: compare only with
    a baseline measured in the same call.
    """
    from torcs_lab.training.bench import run_bench

    check_track(track)
    res = run_bench(steps, runs, repeats, warmup, track,
                    progress=None if as_json else lambda m: typer.echo(m, err=True),
                    buffer_size=buffer_size)
    if (s := _json_or_machine(res, as_json)) is None:
        return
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
    for key, what in (("inline_update", "update on the loop's thread"),
                      ("update_thread", "the update thread")):
        typer.echo(f"1 run, {what}: median {res[key + '_steps_per_s']:8.1f} steps/s   "
                   "samples " + ", ".join(f"{x:.1f}" for x in res[key + "_samples"]))
    typer.echo(f"the update thread / the loop's thread: {res['update_thread_ratio']:.2f}x "
               f"(the default: {'thread' if res['update_thread']['single'] else 'loop'})")
    il = res["interleaved"]
    ms = il["ms_per_step"]
    typer.echo(f"interleaved in one process ({il['blocks']['thread']} turns of "
               f"{il['block_steps']} steps each): update thread {ms['thread']:.3f} ms/step, "
               f"update on the loop's thread {ms['inline']:.3f}, learner alone "
               f"{ms['learner']:.3f}; thread / learner alone {il['thread_vs_learner']:.3f}, "
               f"loop's thread / learner alone {il['inline_vs_learner']:.3f}, thread / loop's "
               f"thread {il['thread_vs_inline']:.3f}x")
    if res["parallel_steps_per_s"] is not None:
        typer.echo(f"{s['runs']} runs at once: median {res['parallel_steps_per_s']:8.1f} "
                   "steps/s   samples " + ", ".join(f"{x:.1f}" for x in res["parallel_samples"]))
        typer.echo(f"ratio parallel/single: {res['parallel_ratio']:.2f}x "
                   f"(ideal {s['runs']}.00x)")
    mem = res["memory"]
    if mem:
        by_step = ", ".join(f"{step}: {mb:.0f}" for step, mb in mem["rss_mb_by_step"])
        typer.echo(f"memory of 1 run: peak RSS {mem['peak_rss_mb']:.0f} MiB; replay "
                   f"{mem['replay_filled']:,}/{mem['replay_capacity']:,} transitions at the "
                   f"end; RSS MiB by step {by_step}")


@bench_app.command("inputs")
def bench_inputs(
    steps: int = RUN_STEPS_OPTION,
    repeats: int = REPEATS_OPTION,
    warmup: int = WARMUP_OPTION,
    track: str = TRACK_OPTION,
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Training steps/s against the observation's size: all (29 inputs), even (16) and odd
    (15) sensors, the learner alone and one real run each, interleaved per repeat.

    The paper says reducing the state makes training cheaper without measuring it; the
    ratios to `all` (the baseline, measured in the same call) say by how much.
    """
    from torcs_lab.training.bench import run_inputs_bench

    check_track(track)
    res = run_inputs_bench(steps, repeats, warmup, track,
                           progress=None if as_json else lambda m: typer.echo(m, err=True))
    if (s := _json_or_machine(res, as_json)) is None:
        return
    typer.echo(f"settings: {s['steps']} measured steps after {s['warmup']} warm-up steps, "
               f"track {s['track']}, batch 32, 1 thread, {s['repeats']} repeats, "
               f"baseline {s['baseline']}")
    for row in res["masks"]:
        typer.echo(f"{row['mask']:>5} ({row['inputs']:2d} inputs): learner alone "
                   f"{row['learner_steps_per_s']:7.1f} steps/s "
                   f"({row['learner_ratio_vs_base']:.3f}x), training "
                   f"{row['steps_per_s']:7.1f} steps/s ({row['ratio_vs_base']:.3f}x), "
                   f"{row['ms_per_step']:.2f} ms/step")


@bench_app.command("db")
def bench_db(
    runs: int = typer.Option(None, "--runs", min=1,
                             help="Runs in the synthetic database (default: the benchmark's)."),
    episodes: int = typer.Option(None, "--episodes", min=1,
                                 help="Episodes in the large database (default: the "
                                 "benchmark's)."),
    small_episodes: int = typer.Option(None, "--small-episodes", min=1,
                                       help="Episodes in the small database measured in the "
                                       "same call (the baseline)."),
    repeats: int = typer.Option(3, "--repeats", min=1, help="Repeats; medians are reported."),
    postgres: str = typer.Option(None, "--postgres", metavar="URL",
                                 help="Also measure this (empty) PostgreSQL database."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """How the reading commands (--help, runs, show, compare, report, export) scale with
    the size of the results database: wall time and peak memory, large vs small."""
    from torcs_lab.db.bench import run_db_bench

    given = {"runs": runs, "episodes": episodes, "small_episodes": small_episodes}
    with err.status("building the databases and timing the commands"):
        res = run_db_bench(**{k: v for k, v in given.items() if v is not None},
                           repeats=repeats, postgres_url=postgres)
    if _json_or_machine(res, as_json) is None:
        return
    targets = [k for k in ("sqlite_small", "sqlite", "postgresql") if k in res]
    for name in targets:
        t = res[name]
        typer.echo(f"{name}: {t['runs']} runs, {t['episodes']:,} episodes, built in "
                   f"{t['build_s']} s")
        for cmd, m in t["commands"].items():
            typer.echo(f"  {cmd:16} median {m['median_s']:6.2f} s  "
                       f"peak {m['peak_rss_mb']:6.0f} MiB")
    typer.echo("growth large/small: " + ", ".join(
        f"{k} {v:.2f}x" for k, v in res["growth_vs_small"].items()))


@bench_app.command("cluster")
def bench_cluster(
    runs: int = typer.Option(4, "--runs", min=1, help="Short runs per executor and round."),
    steps: int = typer.Option(DEFAULT_STEPS, "--steps", min=100,
                              help="Training steps per run after the warm-up."),
    warmup: int = typer.Option(DEFAULT_WARMUP, "--warmup", min=32,
                               help="Warm-up steps (no updates) per run."),
    workers: int = typer.Option(None, "--workers", min=1,
                                help="Runs at once on either executor (default: cores)."),
    repeats: int = typer.Option(1, "--repeats", min=1,
                                help="Rounds (local, then Ray, each round); medians."),
    track: str = typer.Option(DEFAULT_TRACK, "--track", metavar="TRACK", help="Track driven."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    trainer: str = typer.Option(None, "--trainer", hidden=True, envvar="TORCS_LAB_TRAINER",
                                help="Trainer class as module:Class or file.py:Class (tests)."),
) -> None:
    """N short real runs on the Ray executor against the local executor, same machine.

    Throughput (summed steps over the batch's wall time, start-up included) of both and
    their ratio (Ray / local), Ray's start-up and its cost per run (task submitted ->
    running on its node). A local Ray on 127.0.0.1 is started for it.
    """
    from torcs_lab.experiments.cluster import ClusterError
    from torcs_lab.experiments.cluster_bench import run_cluster_bench

    check_track(track)
    try:
        res = run_cluster_bench(runs, steps, warmup, workers, track, repeats, trainer,
                                progress=None if as_json else lambda m: typer.echo(m, err=True))
    except ClusterError as e:
        raise fail(str(e), 1) from None
    if (s := _json_or_machine(res, as_json)) is None:
        return
    typer.echo(f"settings: {s['runs']} runs of {s['steps'] + s['warmup']:,} steps "
               f"({s['warmup']} warm-up), {s['at_once']} at a time, track {s['track']}, "
               f"{s['repeats']} round(s)")
    typer.echo(f"local executor: {res['local_steps_per_s']:8.1f} steps/s")
    typer.echo(f"Ray executor:   {res['ray_steps_per_s']:8.1f} steps/s   ratio "
               f"{res['ratio']:.3f} (goal >= 0.9)")
    typer.echo(f"Ray start: {res['ray_start_s']:.1f} s once; per run (submitted -> running): "
               f"median {res['startup_s_median']} s, max {res['startup_s_max']} s")


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
