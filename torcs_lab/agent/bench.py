"""The measurements behind ``torcs-lab bench update`` and ``torcs-lab bench learn``.

``run_update_bench`` measures gradient updates per second of the paper's networks
(29 inputs, actor 300/400 with LayerNorm, critic 300/600, batch 32 by default) three ways in
the same process: our ``DDPGAgent.update`` (``update_impl``, default ``fused``), the same
agent with ``update_impl="autograd"`` (the plain torch.autograd reference update documented
in ``torcs_lab.agent.ddpg``: the "eager" baseline), and stable-baselines3's DDPG ``train()``
with the same widths and batch size on a trivial env.

The same run also measures the update's floor (issue #10): the time of exactly the matrix
products one fused update performs (``products.update_products``: forward and backward,
the same shapes, transposes, strides and thread count; each product timed alone in a loop
through the native update's own GEMM route, MKL's sgemm, or ``torch.mm`` without the native
build), plus one fused Adam step over both networks' parameters (``torch._fused_adam_``,
PyTorch's own kernel, one call) and one soft update of both target networks
(``torch._foreach_lerp_``, one call), each timed alone. ``overhead_vs_floor`` is
``ms_per_update / floor_ms``. The floor's parts are timed in the same round-robin as the
contenders, right after our block, and each part's median counts.

``paired`` holds the same ratios taken within each repeat (our block and the floor measured
back to back, SB3 a few seconds later) and their medians over the repeats: on a VM whose speed
changes in phases of seconds to minutes, a ratio of two medians can pair one phase's update
with another's floor; a ratio within each repeat mostly does not.

``run_learn_bench`` is the full Pendulum-v1 correctness check (issue #3).

Plain functions returning the result dicts that ``--json`` prints; the commands live in
``torcs_lab.cli.bench_cmds``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from torcs_lab.agent.ddpg import DDPGAgent
from torcs_lab.common.config import AgentConfig
from torcs_lab.machine import load_1m, machine_info

OBS_DIM = 29
ACTION_DIM = 3
CAPACITY = 5_000


def _filled_agent(batch: int, capacity: int, impl: str) -> DDPGAgent:
    """The paper's agent (29 inputs, TORCS's output activations), its buffer full."""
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


def _updates(agent: DDPGAgent, n: int) -> Callable[[], None]:
    def block() -> None:
        for _ in range(n):
            agent.update()

    return block


class Floor:
    """The parts of the update's floor for ``agent``'s networks and batch (see the module
    docstring), each timed alone by ``measure``."""

    def __init__(self, agent: DDPGAgent, reps: int = 20) -> None:
        from torcs_lab.agent import native
        from torcs_lab.agent.products import update_products

        cfg = agent.config
        self.products = update_products(agent.obs_dim, agent.action_dim, cfg.actor_hidden,
                                        cfg.critic_hidden, cfg.batch_size)
        self.reps = int(reps)
        self._mod = native.load()
        self.method = ("sgemm_ through the native update's own GEMM route, each product "
                       "alone" if self._mod is not None else "torch.mm, each product alone")
        if self._mod is not None and self._mod.gemm_backend() != "sgemm_":
            self.method = "at::mm_out through the native update's own GEMM route"
        n_a = sum(p.numel() for p in agent.actor.parameters())
        n_c = sum(p.numel() for p in agent.critic.parameters())
        gen = torch.Generator().manual_seed(0)
        self.params = [torch.randn(n, generator=gen) * 0.05 for n in (n_a, n_c)]
        self.grads = [torch.randn(n, generator=gen) * 1e-3 for n in (n_a, n_c)]
        self.m = [torch.zeros(n) for n in (n_a, n_c)]
        self.v = [torch.zeros(n) for n in (n_a, n_c)]
        self.targets = [p.clone() for p in self.params]
        self.steps = [torch.zeros(()), torch.zeros(())]
        self.tau = cfg.tau
        self.n_params = n_a + n_c
        self._torch_ops = None if self._mod is not None else self._torch_products()

    @property
    def mflop(self) -> float:
        return sum(p.flops for p in self.products) / 1e6

    def _torch_products(self) -> list[Callable[[], Any]]:
        ops = []
        for p in self.products:
            a = torch.randn((p.k, p.lda) if p.ta else (p.m, p.lda))
            b = torch.randn((p.n, p.ldb) if p.tb else (p.k, p.ldb))
            a = a[:, :p.m].t() if p.ta else a[:, :p.k]
            b = b[:, :p.k].t() if p.tb else b[:, :p.n]
            c = torch.empty((p.m, p.ldc))[:, :p.n]
            ops.append(lambda a=a, b=b, c=c: torch.mm(a, b, out=c))
        return ops

    def gemm_s(self) -> float:
        """Seconds for all the products, each timed alone (``reps`` calls)."""
        if self._mod is not None:
            return sum(self._mod.time_gemm(*p[:8], reps=self.reps, blocks=1)
                       for p in self.products)
        assert self._torch_ops is not None
        return sum(_per_call(op, self.reps) for op in self._torch_ops)

    def adam_s(self) -> float:
        def step() -> None:
            for t in self.steps:
                t.add_(1)
            torch._fused_adam_(self.params, self.grads, self.m, self.v, [], self.steps,
                               amsgrad=False, lr=1e-4, beta1=0.9, beta2=0.999,
                               weight_decay=0.0, eps=1e-8, maximize=False, grad_scale=None,
                               found_inf=None)

        return _per_call(step, self.reps)

    def target_s(self) -> float:
        return _per_call(lambda: torch._foreach_lerp_(self.targets, self.params, self.tau),
                         self.reps)


def _per_call(fn: Callable[[], Any], reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def run_update_bench(batch: int = 32, threads: int | None = None, repeats: int = 5,
                     n: int = 200, impl: str = "fused", sb3: bool = True,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Measure updates/s (ours, the autograd reference as "eager", SB3) and the update's
    floor (see the module docstring); returns the result.

    The three and the floor's parts are timed round-robin (per repeat: our block of ``n``
    updates, the floor, then the others' blocks) so that a change in machine load hits all
    of them alike; each rate and each part is the median over repeats, and ``paired`` has
    each repeat's own ratios and their medians.
    """
    if threads is not None:
        torch.set_num_threads(threads)
    say = progress or (lambda _msg: None)
    say("setting up")
    machine = machine_info()
    agent = _filled_agent(batch, CAPACITY, impl)
    t0 = time.perf_counter()
    agent.update()
    first_s = time.perf_counter() - t0
    eager = _filled_agent(batch, CAPACITY, "autograd")
    contenders: dict[str, Callable[[], None]] = {
        "ours": _updates(agent, n), "eager": _updates(eager, n)}
    if sb3:
        train = _sb3_trainer(batch, CAPACITY)
        if train is not None:
            contenders["sb3"] = lambda: train(n)
    for fn in contenders.values():  # warm-up
        fn()
    floor = Floor(agent)
    parts: dict[str, Callable[[], float]] = {
        "gemm": floor.gemm_s, "adam": floor.adam_s, "target": floor.target_s}
    for fn in parts.values():  # warm-up
        fn()
    rates: dict[str, list[float]] = {k: [] for k in contenders}
    floor_ms: dict[str, list[float]] = {k: [] for k in parts}
    loads = []
    for r in range(repeats):
        say(f"repeat {r + 1}/{repeats}")
        loads.append(load_1m())
        for name, fn in contenders.items():
            t0 = time.perf_counter()
            fn()
            rates[name].append(n / (time.perf_counter() - t0))
            if name == "ours":  # the floor right after our block: the pair shares the phase
                for part_name, part in parts.items():
                    floor_ms[part_name].append(part() * 1e3)
    med = {k: statistics.median(v) for k, v in rates.items()}
    ours, eager_rate = med["ours"], med["eager"]
    sb3_rate = med.get("sb3", float("nan"))
    f_med = {k: statistics.median(v) for k, v in floor_ms.items()}
    floor_total = sum(f_med.values())
    per_floor = [(1e3 / rates["ours"][r]) / sum(floor_ms[k][r] for k in parts)
                 for r in range(repeats)]
    per_sb3 = [rates["ours"][r] / rates["sb3"][r] for r in range(repeats)] if "sb3" in med \
        else []
    paired = {"overhead_vs_floor": statistics.median(per_floor),
              "ratio_vs_sb3": statistics.median(per_sb3) if per_sb3 else None,
              "overhead_vs_floor_each": per_floor, "ratio_vs_sb3_each": per_sb3}
    return {
        "updates_per_s": ours, "eager_updates_per_s": eager_rate, "sb3_updates_per_s": sb3_rate,
        "ratio_vs_eager": ours / eager_rate,
        "ratio_vs_sb3": ours / sb3_rate if "sb3" in med else None,
        "ms_per_update": 1e3 / ours, "first_update_s": first_s,
        "floor_ms": floor_total, "gemm_floor_ms": f_med["gemm"],
        "adam_floor_ms": f_med["adam"], "target_floor_ms": f_med["target"],
        "overhead_vs_floor": (1e3 / ours) / floor_total, "paired": paired,
        "floor": {"products": len(floor.products), "mflop": floor.mflop,
                  "parameters": floor.n_params, "gemm_method": floor.method,
                  "reps_per_part": floor.reps, "samples_ms": floor_ms},
        "all": rates,
        "load_avg_1m_during": loads,
        "settings": {"batch": batch, "threads": torch.get_num_threads(), "repeats": repeats,
                     "updates_per_repeat": n, "update_impl": impl,
                     "update_backend": agent.update_backend,
                     "eager_update_impl": "autograd", "obs_dim": OBS_DIM,
                     "actor": [300, 400], "critic": [300, 600], "norm": "layer"},
        "machine": machine,
    }


def seeds_needed(seeds: int) -> int:
    """How many seeds must reach the bar for ``bench learn`` to pass: 2 (of 3), or all."""
    return min(2, seeds)


def run_learn_bench(seeds: int = 3, steps: int = 30_000, threads: int | None = None,
                    progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Train Pendulum-v1 for ``steps`` steps per seed 0..seeds-1 and evaluate each.

    ``progress(seed, step)`` is called after every training episode. The result passes when
    at least ``seeds_needed(seeds)`` seeds reach ``PENDULUM_BAR``.
    """
    from torcs_lab.agent.known_task import PENDULUM_BAR, train_pendulum

    if threads is not None:
        torch.set_num_threads(threads)
    machine = machine_info()
    results = []
    for seed in range(seeds):
        def on_episode(step: int, _ret: float | None, seed: int = seed) -> None:
            if progress is not None:
                progress(seed, step)

        results.append(train_pendulum(seed=seed, steps=steps, progress=on_episode))
    passed = sum(r.mean_return >= PENDULUM_BAR for r in results) >= seeds_needed(seeds)
    return {"steps": steps, "bar": PENDULUM_BAR, "passed": passed,
            "seeds": [{"seed": r.seed, "mean_return": r.mean_return,
                       "eval_returns": r.eval_returns, "wall_s": r.wall_s,
                       "updates": r.updates} for r in results],
            "threads": torch.get_num_threads(), "machine": machine}
