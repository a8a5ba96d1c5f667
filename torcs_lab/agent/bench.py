"""``torcs-lab bench update`` and ``torcs-lab bench learn``.

``bench update`` measures gradient updates per second of the paper's networks (29 inputs,
actor 300/400 with LayerNorm, critic 300/600, batch 32 by default) three ways in the same
process: our ``DDPGAgent.update``, a plain eager PyTorch implementation of the same update
written here (the straightforward way: nn.Sequential, default Adam, per-parameter soft update,
critic weight gradients built during the actor step, a new batch tensor per update), and
stable-baselines3's DDPG ``train()`` with the same widths and batch size on a trivial env.

``bench learn`` is the full Pendulum-v1 correctness check (issue #3).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import typer
from torch import nn

from torcs_lab.agent.ddpg import DDPGAgent
from torcs_lab.common.config import AgentConfig
from torcs_lab.machine import cpu_model, load_1m

OBS_DIM = 29
ACTION_DIM = 3


# --------------------------------------------------------------------------- plain eager


class _EagerDDPG:
    """The straightforward PyTorch DDPG update (the baseline; same maths as DDPGAgent)."""

    def __init__(self, batch: int, capacity: int, seed: int = 0) -> None:
        torch.manual_seed(seed)

        def actor() -> nn.Module:
            return nn.Sequential(nn.Linear(OBS_DIM, 300), nn.LayerNorm(300), nn.ReLU(),
                                 nn.Linear(300, 400), nn.LayerNorm(400), nn.ReLU(),
                                 nn.Linear(400, ACTION_DIM), nn.Tanh())

        class Critic(nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.l1 = nn.Linear(OBS_DIM, 300)
                self.l2 = nn.Linear(300 + ACTION_DIM, 600)
                self.l3 = nn.Linear(600, 1)

            def forward(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
                h = torch.relu(self.l1(s))
                return self.l3(torch.relu(self.l2(torch.cat([h, a], 1))))

        import copy

        self.actor, self.critic = actor(), Critic()
        self.actor_t, self.critic_t = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-4)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=1e-3)
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.s = rng.standard_normal((capacity, OBS_DIM)).astype(np.float32)
        self.a = rng.uniform(-1, 1, (capacity, ACTION_DIM)).astype(np.float32)
        self.r = rng.standard_normal(capacity).astype(np.float32)
        self.s2 = rng.standard_normal((capacity, OBS_DIM)).astype(np.float32)
        self.d = (rng.random(capacity) < 0.01).astype(np.float32)
        self.batch = batch

    def update(self) -> None:
        i = self.rng.integers(0, len(self.s), self.batch)
        s, a = torch.as_tensor(self.s[i]), torch.as_tensor(self.a[i])
        r, s2 = torch.as_tensor(self.r[i]).unsqueeze(1), torch.as_tensor(self.s2[i])
        d = torch.as_tensor(self.d[i]).unsqueeze(1)
        with torch.no_grad():
            y = r + 0.99 * (1 - d) * self.critic_t(s2, self.actor_t(s2))
        critic_loss = nn.functional.mse_loss(self.critic(s, a), y)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        actor_loss = -self.critic(s, self.actor(s)).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        with torch.no_grad():
            for net, tgt in ((self.actor, self.actor_t), (self.critic, self.critic_t)):
                for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                    tp.mul_(1 - 0.001).add_(0.001 * p)


# --------------------------------------------------------------------------- harness


def _filled_agent(batch: int, capacity: int, impl: str) -> DDPGAgent:
    cfg = AgentConfig(batch_size=batch, buffer_size=capacity, warmup_steps=0)
    agent = DDPGAgent(OBS_DIM, np.array([-1, 0, 0], np.float32), np.ones(3, np.float32), cfg,
                      output_activations=("tanh", "sigmoid", "sigmoid"), update_impl=impl)
    rng = np.random.default_rng(0)
    s = rng.standard_normal((capacity, OBS_DIM)).astype(np.float32)
    for i in range(capacity):
        agent.observe(s[i], rng.random(3, dtype=np.float32), float(rng.standard_normal()),
                      s[(i + 1) % capacity], bool(rng.random() < 0.01), False)
    return agent


def _sb3_trainer(batch: int, capacity: int) -> Callable[[int], None] | None:
    """SB3 DDPG with the paper's widths, its buffer filled from a trivial env."""
    try:
        import gymnasium as gym
        from stable_baselines3 import DDPG
    except ImportError:  # pragma: no cover - dev dependency
        return None

    class Trivial(gym.Env):
        """Constant-dynamics env with the TORCS shapes (29 obs, 3 actions): only for timing."""

        observation_space = gym.spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

        def reset(self, *, seed: int | None = None, options: dict | None = None):  # noqa: ANN201
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action: np.ndarray):  # noqa: ANN201
            return self.observation_space.sample(), 0.0, False, False, {}

    model = DDPG("MlpPolicy", Trivial(), batch_size=batch, buffer_size=capacity,
                 learning_starts=capacity, train_freq=capacity + 1, gradient_steps=0,
                 policy_kwargs={"net_arch": {"pi": [300, 400], "qf": [300, 600]}},
                 device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=capacity)  # fills the buffer, no training

    def train(n: int) -> None:
        model.train(gradient_steps=n, batch_size=batch)

    return train


def machine() -> dict[str, Any]:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "torch": torch.__version__,
            "python": platform.python_version(), "load_avg_1m": load_1m()}


def run_update_bench(batch: int = 32, threads: int | None = None, repeats: int = 5,
                     n: int = 200, impl: str = "fused", sb3: bool = True,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Measure updates/s (ours, plain eager, SB3); returns the result dict.

    The three are timed round-robin (one block of ``n`` updates each per repeat) so that a
    change in machine load hits all of them alike; each rate is the median over repeats.
    """
    if threads is not None:
        torch.set_num_threads(threads)
    say = progress or (lambda _msg: None)
    capacity = 5_000
    say("setting up")
    agent = _filled_agent(batch, capacity, impl)
    t0 = time.perf_counter()
    agent.update()
    first_s = time.perf_counter() - t0
    eager = _EagerDDPG(batch, capacity)
    contenders: dict[str, Callable[[], None]] = {
        "ours": lambda: [agent.update() for _ in range(n)] and None,
        "eager": lambda: [eager.update() for _ in range(n)] and None,
    }

    if sb3:
        train = _sb3_trainer(batch, capacity)
        if train is not None:
            contenders["sb3"] = lambda: train(n)
    for fn in contenders.values():  # warm-up
        fn()
    rates: dict[str, list[float]] = {k: [] for k in contenders}
    loads = []
    for r in range(repeats):
        say(f"repeat {r + 1}/{repeats}")
        loads.append(load_1m())
        for name, fn in contenders.items():
            t0 = time.perf_counter()
            fn()
            rates[name].append(n / (time.perf_counter() - t0))
    med = {k: statistics.median(v) for k, v in rates.items()}
    ours, eager_rate = med["ours"], med["eager"]
    sb3_rate = med.get("sb3", float("nan"))
    return {
        "updates_per_s": ours, "eager_updates_per_s": eager_rate, "sb3_updates_per_s": sb3_rate,
        "ratio_vs_eager": ours / eager_rate,
        "ratio_vs_sb3": ours / sb3_rate if "sb3" in med else None,
        "ms_per_update": 1e3 / ours, "first_update_s": first_s,
        "all": rates,
        "settings": {"batch": batch, "threads": torch.get_num_threads(), "repeats": repeats,
                     "updates_per_repeat": n, "update_impl": impl,
                     "obs_dim": OBS_DIM,
                     "actor": [300, 400], "critic": [300, 600], "norm": "layer"},
        "machine": {**machine(), "load_avg_1m_during": loads},
    }


# --------------------------------------------------------------------------- CLI


def register(bench_app: typer.Typer) -> None:
    @bench_app.command("update")
    def bench_update(
        batch: int = typer.Option(32, "--batch", min=1, help="Minibatch size."),
        threads: int = typer.Option(None, "--threads", min=1,
                                    help="torch.set_num_threads (default: torch's choice)."),
        repeats: int = typer.Option(5, "--repeats", min=1, help="Timed blocks; the median counts."),
        updates: int = typer.Option(200, "--updates", min=1, help="Updates per timed block."),
        impl: str = typer.Option("fused", "--impl",
                                 help="Our update: fused (default) or autograd."),
        sb3: bool = typer.Option(True, "--sb3/--no-sb3", help="Also time stable-baselines3."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Gradient updates/s of the paper's DDPG networks (29 inputs): ours vs a plain eager
        PyTorch update vs stable-baselines3 DDPG, measured side by side in this run."""
        from rich.console import Console

        console = Console(stderr=True)
        if impl not in ("fused", "autograd"):
            raise typer.BadParameter(f"--impl {impl!r}; allowed: fused, autograd")
        with console.status("measuring") as status:
            res = run_update_bench(batch, threads, repeats, updates, impl, sb3,
                                   progress=lambda m: status.update(f"measuring {m}"))
        if as_json:
            typer.echo(json.dumps(res))
            return
        m, s = res["machine"], res["settings"]
        typer.echo(f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, "
                   f"load {m['load_avg_1m']:.2f}")
        typer.echo(f"settings: batch {s['batch']}, threads {s['threads']}, median of "
                   f"{s['repeats']} x {s['updates_per_repeat']} updates, impl {s['update_impl']}")
        typer.echo(f"ours        {res['updates_per_s']:8.1f} updates/s "
                   f"({res['ms_per_update']:.2f} ms per update, {s['update_impl']})")
        typer.echo(f"plain eager {res['eager_updates_per_s']:8.1f} updates/s  "
                   f"ours/eager = {res['ratio_vs_eager']:.2f}x")
        if res["ratio_vs_sb3"] is not None:
            typer.echo(f"SB3 DDPG    {res['sb3_updates_per_s']:8.1f} updates/s  "
                       f"ours/SB3 = {res['ratio_vs_sb3']:.2f}x")

    @bench_app.command("learn")
    def bench_learn(
        seeds: int = typer.Option(3, "--seeds", min=1, help="Seeds 0..N-1."),
        steps: int = typer.Option(30_000, "--steps", min=1, help="Env steps per seed."),
        threads: int = typer.Option(None, "--threads", min=1, help="torch.set_num_threads."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ) -> None:
        """Pendulum-v1 correctness check: mean return of the deterministic policy over 10
        evaluation episodes after STEPS steps, per seed; passes when >= -250 for at least
        2 of 3 seeds (exit code 1 otherwise)."""
        from rich.progress import Progress

        from torcs_lab.agent.known_task import PENDULUM_BAR, train_pendulum

        if threads is not None:
            torch.set_num_threads(threads)
        results = []
        with Progress(transient=True) as prog:
            for seed in range(seeds):
                task = prog.add_task(f"seed {seed}", total=steps)
                results.append(train_pendulum(
                    seed=seed, steps=steps,
                    progress=lambda s, _r, t=task: prog.update(t, completed=s)))
        need = min(2, seeds)
        passed = sum(r.mean_return >= PENDULUM_BAR for r in results) >= need
        out = {"steps": steps, "bar": PENDULUM_BAR, "passed": passed,
               "seeds": [{"seed": r.seed, "mean_return": r.mean_return,
                          "eval_returns": r.eval_returns, "wall_s": r.wall_s,
                          "updates": r.updates} for r in results],
               "threads": torch.get_num_threads(), "machine": machine()}
        if as_json:
            typer.echo(json.dumps(out))
        else:
            for r in results:
                typer.echo(f"seed {r.seed}: mean eval return {r.mean_return:8.1f} "
                           f"({r.wall_s:.0f} s, {r.updates} updates)")
            typer.echo(f"{'PASS' if passed else 'FAIL'}: >= {PENDULUM_BAR} needed for "
                       f"{need} of {seeds} seeds")
        if not passed:
            raise typer.Exit(1)
